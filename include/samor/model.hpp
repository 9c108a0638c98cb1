// SPDX-License-Identifier: MIT
// The models: the SAMoR part tokenizer (RVQ-VAE over part tokens) and its building blocks.
#pragma once

#include <samor/model/config.hpp>
#include <samor/model/graph_block.hpp>
#include <samor/model/name_embedding.hpp>
#include <samor/model/rvq.hpp>
#include <samor/model/skeleton_encoding.hpp>
#include <samor/model/skeleton_inputs.hpp>
#include <samor/model/tokenizer.hpp>
#include <samor/model/clip_codec.hpp>
#include <samor/model/trainer.hpp>
#include <samor/model/time_embedding.hpp>
#include <samor/model/generator_config.hpp>
#include <samor/model/mask_schedule.hpp>
#include <samor/model/text_encoder.hpp>
#include <samor/model/text_table.hpp>
#include <samor/model/skeleton_pool.hpp>
#include <samor/model/token_transformer.hpp>
#include <samor/model/generator.hpp>
#include <samor/model/generation.hpp>
#include <samor/model/generator_trainer.hpp>
