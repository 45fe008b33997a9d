// Entry points of the CPU rasterizer extension (bound in composite.cpp).
#pragma once

#include <ATen/ATen.h>

#include <vector>

// (block, Gaussian) lists of the 3DGS tile binning refined to block x block pixel blocks; see binning.cpp.
std::vector<at::Tensor> bin_blocks(at::Tensor m2d, at::Tensor con, at::Tensor opa, at::Tensor radii,
                                      at::Tensor order, int64_t width, int64_t height, int64_t tile,
                                      int64_t block, double alpha_min);
