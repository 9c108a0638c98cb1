// SPDX-License-Identifier: MIT
// Evaluation: motion reconstruction metrics in normalized units; metrics of generated motion;
// statistics of how a clip moves (the zoo against real capture); the independent evaluator of
// generated motion (a skeleton-agnostic motion descriptor, motion and text encoders trained apart).
#pragma once

#include <samor/eval/metrics.hpp>
#include <samor/eval/ground_contact.hpp>
#include <samor/eval/limb_crossings.hpp>
#include <samor/eval/generation_metrics.hpp>
#include <samor/eval/motion_statistics.hpp>
#include <samor/eval/motion_descriptor.hpp>
#include <samor/eval/motion_text_evaluator.hpp>
