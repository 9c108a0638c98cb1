# SPDX-License-Identifier: MIT
# Micro-benchmarks of the tensor core (Google Benchmark). One translation unit per area.
# Build one target at a time on small machines, e.g.
#   cmake --preset release && cmake --build --preset release --target bench_elementwise
# Results and the commands that produced them: bench/RESULTS.md.

find_package(benchmark REQUIRED)

# samor benchmarks: samor (EIGEN_DONT_PARALLELIZE comes with it), -march=native.
function(samor_add_benchmark name)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE samor_under_test samor_native samor_warnings
                                        benchmark::benchmark_main)
endfunction()

samor_add_benchmark(bench_elementwise)
samor_add_benchmark(bench_gemm)
samor_add_benchmark(bench_reduce)

# Eigen with its own OpenMP parallelism, the multi-threaded GEMM baseline. It must not link
# samor, whose target defines EIGEN_DONT_PARALLELIZE.
find_package(OpenMP COMPONENTS CXX)
if(OpenMP_CXX_FOUND)
  add_executable(bench_gemm_eigen_omp bench_gemm_eigen_omp.cpp)
  target_compile_features(bench_gemm_eigen_omp PRIVATE cxx_std_20)
  target_link_libraries(bench_gemm_eigen_omp PRIVATE Eigen3::Eigen OpenMP::OpenMP_CXX samor_native
                                                     samor_warnings benchmark::benchmark_main)
else()
  message(STATUS "samor: OpenMP not found; bench_gemm_eigen_omp is not built")
endif()

# Autograd and modules at the reference configuration (counterpart: bench/torch/bench_block.py).
samor_add_benchmark(bench_nn)

# The whole tokenizer at the reference configuration: a training step and encode+decode
# (counterpart: bench/torch/bench_tokenizer.py).
samor_add_benchmark(bench_tokenizer)

# The MaskGIT generator at the small configuration (counterpart: bench/torch/bench_generator.py).
samor_add_benchmark(bench_generator)
