// SPDX-License-Identifier: MIT
#pragma once
// Skeletons and motion: the joint tree, rotations, forward kinematics.

#include <samor/skeleton/rotation.hpp>
#include <samor/skeleton/skeleton.hpp>
#include <samor/skeleton/kinematics.hpp>
#include <samor/skeleton/graph.hpp>
#include <samor/skeleton/canonical.hpp>
#include <samor/skeleton/features.hpp>
#include <samor/skeleton/grounding.hpp>
#include <samor/skeleton/bone_pairs.hpp>
#include <samor/skeleton/contact_planting.hpp>
#include <samor/skeleton/limb_clearance.hpp>
#include <samor/skeleton/part_slots.hpp>
#include <samor/skeleton/names.hpp>
#include <samor/skeleton/ik.hpp>
#include <samor/skeleton/static_skeleton.hpp>
#include <samor/skeleton/rest_frame.hpp>
#include <samor/skeleton/reexpress.hpp>
#include <samor/skeleton/zoo.hpp>
