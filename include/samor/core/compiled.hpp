// SPDX-License-Identifier: MIT
#pragma once
// The optional compiled part. samor is header-only by default: every translation unit that
// uses PartTokenizer<float> instantiates and compiles all of it (tens of seconds at -O2 each).
// Defining SAMOR_COMPILED (the CMake target samor::compiled does, for whoever links it) turns
// each model header's SAMOR_EXTERN_TEMPLATE line into an explicit instantiation declaration
// (`extern template class ...<float>;`), so those translation units only call the float
// instantiations that src/samor_compiled.cpp defines once. Inline member functions may still be
// inlined where the compiler likes; nothing else changes.
//
//   samor::compiled (CMake)          the float models, trainers, optimizer and layers, prebuilt
//   SAMOR_EXTERN_TEMPLATE(class X<float>);   after the definition of X, in X's namespace
//
// Build src/samor_compiled.cpp with the same flags and ODR-relevant macros as the code that
// links it (-march, SAMOR_ASSERT_THROWS, SAMOR_SHIPPED_MODEL_DIR): it is ordinary source.

#if defined(SAMOR_COMPILED)
#define SAMOR_EXTERN_TEMPLATE(...) extern template __VA_ARGS__
#else
#define SAMOR_EXTERN_TEMPLATE(...) static_assert(true)
#endif
