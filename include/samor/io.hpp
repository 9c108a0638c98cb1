// SPDX-License-Identifier: MIT
#pragma once
// File input and output: BVH motion files, safetensors checkpoints.

#include <samor/io/bvh.hpp>
#include <samor/io/atomic_file.hpp>
#include <samor/io/safetensors.hpp>
#include <samor/io/checkpoint.hpp>
#include <samor/io/render.hpp>
#include <samor/io/plot.hpp>
#include <samor/io/view_page.hpp>
