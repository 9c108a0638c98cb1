// SPDX-License-Identifier: MIT
#pragma once
// The MaskGIT generator over the tokenizer's codes: configuration, the masking schedule, the
// built-in text encoder and precomputed text tables, the target rig's vector, the token
// transformer, batches of codes and their training noise, the masked base stage and residual
// stage, guided decoding and part editing.

#include <samor/generator/generator_config.hpp>
#include <samor/generator/mask_schedule.hpp>
#include <samor/generator/text_encoder.hpp>
#include <samor/generator/text_table.hpp>
#include <samor/generator/skeleton_pool.hpp>
#include <samor/generator/token_transformer.hpp>
#include <samor/generator/generator_batch.hpp>
#include <samor/generator/masking_noise.hpp>
#include <samor/generator/mask_generator.hpp>
#include <samor/generator/generation.hpp>
