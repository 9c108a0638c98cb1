// SPDX-License-Identifier: MIT
// Evaluation: motion reconstruction metrics in normalized units; metrics of generated motion.
#pragma once

#include <samor/eval/metrics.hpp>
#include <samor/eval/generation_metrics.hpp>
