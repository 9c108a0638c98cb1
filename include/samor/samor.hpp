// SPDX-License-Identifier: MIT
#pragma once
// Everything samor offers, one include.

#include <samor/core.hpp>
#include <samor/autograd.hpp>
#include <samor/nn.hpp>
#include <samor/optim.hpp>
#include <samor/skeleton.hpp>
#include <samor/io.hpp>
#include <samor/data.hpp>
#include <samor/eval.hpp>
#include <samor/model.hpp>
#include <samor/api.hpp>
