// SPDX-License-Identifier: MIT
// Evaluation: motion reconstruction metrics in normalized units; metrics of generated motion;
// statistics of how a clip moves (the zoo against real capture).
#pragma once

#include <samor/eval/metrics.hpp>
#include <samor/eval/generation_metrics.hpp>
#include <samor/eval/motion_statistics.hpp>
