// SPDX-License-Identifier: MIT
#pragma once
// The SAMoR part tokenizer: configuration, skeleton encoding (rest-pose anchors, joint names,
// graph bias), graph blocks, pooling into K part tokens, residual vector quantization with one
// shared codebook, decoding on any target rig, its losses, and whole clips through it.

#include <samor/tokenizer/tokenizer_config.hpp>
#include <samor/tokenizer/time_embedding.hpp>
#include <samor/tokenizer/name_embedding.hpp>
#include <samor/tokenizer/skeleton_inputs.hpp>
#include <samor/tokenizer/skeleton_encoding.hpp>
#include <samor/tokenizer/graph_block.hpp>
#include <samor/tokenizer/tokenizer_encoder.hpp>
#include <samor/tokenizer/part_pooling.hpp>
#include <samor/tokenizer/token_projection.hpp>
#include <samor/tokenizer/rvq.hpp>
#include <samor/tokenizer/tokenizer_decoder.hpp>
#include <samor/tokenizer/tokenizer_losses.hpp>
#include <samor/tokenizer/trajectory_loss.hpp>
#include <samor/tokenizer/part_tokenizer.hpp>
#include <samor/tokenizer/clip_codec.hpp>
