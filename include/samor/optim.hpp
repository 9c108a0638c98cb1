// SPDX-License-Identifier: MIT
#pragma once
// Optimizers, gradient clipping and learning-rate schedules.

#include <samor/optim/adam.hpp>
#include <samor/optim/schedule.hpp>
