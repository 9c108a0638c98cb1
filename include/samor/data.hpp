// SPDX-License-Identifier: MIT
#pragma once
// The dataset layer: clips (canonical frame, features, graph, part slots, names), curation,
// loading BVH directories and the procedural zoo, splits by character, training windows and
// padded batches and their runs of one size, normalization statistics.

#include <samor/data/clip.hpp>
#include <samor/data/curation.hpp>
#include <samor/data/loader.hpp>
#include <samor/data/split.hpp>
#include <samor/data/windows.hpp>
#include <samor/data/batch.hpp>
#include <samor/data/padding_groups.hpp>
#include <samor/data/root_augmentation.hpp>
#include <samor/data/stats.hpp>
#include <samor/data/training_clips.hpp>
