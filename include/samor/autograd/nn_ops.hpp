// SPDX-License-Identifier: MIT
// The fused differentiable kernels for neural networks, one header each: layer norm
// (normalization_ops.hpp), attention (attention_ops.hpp), temporal convolution and transposed
// convolution (convolution_ops.hpp), bags of embeddings (embedding_ops.hpp), dropout
// (dropout_ops.hpp) and the losses (loss_ops.hpp). The formulas follow PyTorch's definitions so
// that its modules are the reference.
#pragma once

#include <samor/autograd/attention_ops.hpp>
#include <samor/autograd/convolution_ops.hpp>
#include <samor/autograd/dropout_ops.hpp>
#include <samor/autograd/embedding_ops.hpp>
#include <samor/autograd/loss_ops.hpp>
#include <samor/autograd/normalization_ops.hpp>
