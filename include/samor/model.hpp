// SPDX-License-Identifier: MIT
#pragma once
// The models, all in namespace samor::model: the part tokenizer (samor/tokenizer/), the
// MaskGIT generator (samor/generator/) and their training (samor/training/).

#include <samor/tokenizer.hpp>
#include <samor/generator.hpp>
#include <samor/training.hpp>
