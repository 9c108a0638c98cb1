// SPDX-License-Identifier: MIT
#pragma once
// Training both models: sampling, Adam, the run's plan (steps or a time budget), validation,
// exact-resume checkpoints, and the shipped (weights-only) forms: load_tokenizer,
// save_tokenizer, load_generator, save_generator.

#include <samor/training/data_parallel.hpp>
#include <samor/training/tokenizer_trainer.hpp>
#include <samor/training/generator_trainer.hpp>
