// SPDX-License-Identifier: MIT
#pragma once
// Neural-network modules as value types with named parameters.

#include <samor/nn/parameters.hpp>
#include <samor/nn/layers.hpp>
#include <samor/nn/attention.hpp>
#include <samor/nn/sequential.hpp>
