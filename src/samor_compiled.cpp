// SPDX-License-Identifier: MIT
// The compiled part of samor (core/compiled.hpp): the float instantiations of the models, their
// layers, the optimizer and the trainers, defined once here so that code built with
// SAMOR_COMPILED only calls them. CMake builds it as samor::compiled; a project with other flags
// (-march, SAMOR_ASSERT_THROWS) compiles this file itself with those flags and SAMOR_COMPILED.

#include <samor/samor.hpp>

namespace samor {
template class Tape<float>;
}  // namespace samor

namespace samor::nn {
template struct Linear<float>;
template struct LayerNorm<float>;
template struct Embedding<float>;
template class AttentionBias<float>;
template struct MultiHeadAttention<float>;
template struct TransformerBlock<float>;
}  // namespace samor::nn

namespace samor::optim {
template class Adam<float>;
}  // namespace samor::optim

namespace samor::model {
// The tokenizer.
template struct SkeletonEncoding<float>;
template struct GraphBias<float>;
template struct GraphBlock<float>;
template struct NameEmbedding<float>;
template struct TokenizerEncoder<float>;
template struct PartPooling<float>;
template struct TokenProjection<float>;
template class ResidualVQ<float>;
template struct TokenizerDecoder<float>;
template class PartTokenizer<float>;
template class ClipCodec<float>;
// The generator.
template struct TextEncoder<float>;
template struct SkeletonPool<float>;
template struct TokenTransformer<float>;
template class MaskGenerator<float>;
// Training.
template class TrainingLoop<float>;
template class GradientReducer<float>;
template class BasicTokenizerTrainer<float>;
template class BasicGeneratorTrainer<float>;
template class BasicEvaluatorTrainer<float>;
}  // namespace samor::model

namespace samor::eval {
template class MotionTextEvaluator<float>;
}  // namespace samor::eval
