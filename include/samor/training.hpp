// SPDX-License-Identifier: MIT
#pragma once
// Training both models: one training loop (TrainingLoop: Adam, the run's plan in steps or a
// time budget, the update, the job, the run's part of a checkpoint) under each model's
// sampling, losses and validation; exact-resume checkpoints, and the shipped (weights-only) forms: load_tokenizer,
// save_tokenizer, load_generator, save_generator; average_tokenizers (a model soup).

#include <samor/training/data_parallel.hpp>
#include <samor/training/training_loop.hpp>
#include <samor/training/tokenizer_trainer.hpp>
#include <samor/training/generator_trainer.hpp>
#include <samor/training/evaluator_trainer.hpp>
#include <samor/training/model_soup.hpp>
#include <samor/training/thread_replicas.hpp>
