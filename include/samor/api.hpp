// SPDX-License-Identifier: MIT
#pragma once
// The library API: clips and rigs (read, write, render), the tokenizer (encode, decode,
// transfer, compose) and the generator (text to motion, part editing), each an owning
// object with the shortest honest path. Everything below it stays available in its
// namespace (samor::model, samor::data, samor::io, ...).

#include <samor/api/clip.hpp>
#include <samor/api/model_files.hpp>
#include <samor/api/tokenizer.hpp>
#include <samor/api/generator.hpp>
#include <samor/api/view.hpp>
