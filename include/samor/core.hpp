// SPDX-License-Identifier: MIT
#pragma once
// The tensor core: shapes, storage, expressions, views, reductions, matmul,
// indexing ops, random fill, the thread pool and the collectives of a data-parallel job.

#include <samor/core/error.hpp>
#include <samor/core/compiled.hpp>
#include <samor/core/version.hpp>
#include <samor/core/shape.hpp>
#include <samor/core/storage.hpp>
#include <samor/core/threads.hpp>
#include <samor/core/precision.hpp>
#include <samor/core/collective.hpp>
#include <samor/core/thread_job.hpp>
#include <samor/core/simd.hpp>
#include <samor/core/functors.hpp>
#include <samor/core/expr.hpp>
#include <samor/core/assign.hpp>
#include <samor/core/tensor.hpp>
#include <samor/core/views.hpp>
#include <samor/core/elementwise.hpp>
#include <samor/core/reduce.hpp>
#include <samor/core/matmul.hpp>
#include <samor/core/indexing.hpp>
#include <samor/core/random.hpp>
#include <samor/core/factory.hpp>
