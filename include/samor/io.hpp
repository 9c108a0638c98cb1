// SPDX-License-Identifier: MIT
#pragma once
// File input and output: safetensors checkpoints.

#include <samor/io/safetensors.hpp>
#include <samor/io/checkpoint.hpp>
