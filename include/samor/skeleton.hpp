// SPDX-License-Identifier: MIT
#pragma once
// Skeletons and motion: the joint tree, rotations, forward kinematics.

#include <samor/skeleton/rotation.hpp>
#include <samor/skeleton/skeleton.hpp>
#include <samor/skeleton/kinematics.hpp>
