// SPDX-License-Identifier: MIT
#pragma once
// Reverse-mode automatic differentiation: the tape, Var, and the differentiable ops.

#include <samor/autograd/tape.hpp>
#include <samor/autograd/grad_utils.hpp>
#include <samor/autograd/elementwise_ops.hpp>
#include <samor/autograd/shape_ops.hpp>
#include <samor/autograd/reduce_ops.hpp>
#include <samor/autograd/linalg_ops.hpp>
#include <samor/autograd/nn_ops.hpp>
