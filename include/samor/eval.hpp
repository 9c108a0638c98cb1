// SPDX-License-Identifier: MIT
// Evaluation: motion reconstruction metrics in normalized units.
#pragma once

#include <samor/eval/metrics.hpp>
