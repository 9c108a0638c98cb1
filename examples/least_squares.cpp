// SPDX-License-Identifier: MIT
// least_squares: fits y = X w + noise by full-batch gradient descent with the tensor
// core alone (matmul with a transposed view, broadcasting, reductions), and writes
// the loss curve to OUT_DIR/least_squares.csv.
//
//   samor_least_squares [--out DIR] [--rows N] [--features D] [--steps S] [--seed S] [--threads T]

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

#include <samor/samor.hpp>

namespace {

struct Options {
  std::string out = "results";
  samor::index_t rows = 8192, features = 128, steps = 200;
  std::uint64_t seed = 1;
  int threads = 0;
};

[[noreturn]] void usage(const char* argv0, int code) {
  std::fprintf(code ? stderr : stdout,
               "usage: %s [--out DIR] [--rows N] [--features D] [--steps S] [--seed S] [--threads T]\n"
               "Fits a random least-squares problem by gradient descent and writes DIR/least_squares.csv.\n",
               argv0);
  std::exit(code);
}

Options parse(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "%s: %s needs a value\n", argv[0], a.c_str());
        usage(argv[0], 2);
      }
      return argv[++i];
    };
    auto number = [&](const std::string& v) {
      char* end = nullptr;
      const long long n = std::strtoll(v.c_str(), &end, 10);
      if (!end || *end || n <= 0) {
        std::fprintf(stderr, "%s: %s expects a positive integer, got '%s'\n", argv[0], a.c_str(), v.c_str());
        std::exit(2);
      }
      return n;
    };
    if (a == "-h" || a == "--help") usage(argv[0], 0);
    else if (a == "--out") o.out = value();
    else if (a == "--rows") o.rows = number(value());
    else if (a == "--features") o.features = number(value());
    else if (a == "--steps") o.steps = number(value());
    else if (a == "--seed") o.seed = static_cast<std::uint64_t>(number(value()));
    else if (a == "--threads") o.threads = static_cast<int>(number(value()));
    else {
      std::fprintf(stderr, "%s: unknown argument '%s'\n", argv[0], a.c_str());
      usage(argv[0], 2);
    }
  }
  return o;
}

}  // namespace

int main(int argc, char** argv) {
  using namespace samor;
  const Options opt = parse(argc, argv);
  if (opt.threads > 0) set_num_threads(opt.threads);
  const index_t N = opt.rows, D = opt.features;

  Rng rng(opt.seed);
  DTensor<float, 2> x({N, D});        // x: (N, D)
  DTensor<float, 2> w_true({D, 1});   // w_true: (D, 1)
  DTensor<float, 2> noise({N, 1});    // noise: (N, 1)
  fill_normal(x, rng);
  fill_normal(w_true, rng);
  fill_normal(noise, rng, 0.0, 0.1);
  DTensor<float, 2> y = matmul(x, w_true);  // y: (N, 1)
  y += noise;

  DTensor<float, 2> w({D, 1});     // w: (D, 1), starts at zero
  DTensor<float, 2> resid({N, 1});  // resid: (N, 1)
  DTensor<float, 2> grad({D, 1});   // grad: (D, 1)
  const float lr = 0.5f;

  std::error_code ec;
  std::filesystem::create_directories(opt.out, ec);
  const std::string csv_path = opt.out + "/least_squares.csv";
  const std::string tmp_path = csv_path + ".tmp";
  std::ofstream csv(tmp_path);
  if (!csv) {
    std::fprintf(stderr, "least_squares: cannot write %s\n", tmp_path.c_str());
    return 1;
  }
  csv << "step,loss,weight_error\n";

  const auto t0 = std::chrono::steady_clock::now();
  float loss = 0.0f, werr = 0.0f;
  for (index_t step = 0; step <= opt.steps; ++step) {
    resid = matmul(x, w);
    resid -= y;                                              // X w - y
    loss = 0.5f * mean(square(resid));
    werr = std::sqrt(sum(square(w - w_true)) / static_cast<float>(D));
    csv << step << ',' << loss << ',' << werr << '\n';
    if (step % 25 == 0 || step == opt.steps)
      std::printf("step %4ld  loss %.6f  rms weight error %.6f\n", static_cast<long>(step), loss, werr);
    grad = matmul(transpose(x), resid);                      // X^T (X w - y)
    w -= grad * (lr / static_cast<float>(N));
  }
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  csv.close();
  std::filesystem::rename(tmp_path, csv_path, ec);
  if (ec) {
    std::fprintf(stderr, "least_squares: cannot move %s into place: %s\n", tmp_path.c_str(), ec.message().c_str());
    return 1;
  }
  const double gflop = 4.0 * double(N) * double(D) * double(opt.steps + 1) / 1e9;
  std::printf("%ld steps on %ld x %ld in %.3f s (%.1f GFLOP/s of matmul, %d threads)\n",
              static_cast<long>(opt.steps), static_cast<long>(N), static_cast<long>(D), secs, gflop / secs,
              num_threads());
  std::printf("loss curve: %s\n", csv_path.c_str());
  // The noise floor of this problem is 0.5 * 0.1^2 = 0.005: anything far above means no fit.
  return loss < 0.01f ? 0 : 3;
}
