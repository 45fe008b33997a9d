// Entry points of the CPU rasterizer extension (bound in composite.cpp).
#pragma once

#include <ATen/ATen.h>

#include <vector>

// (block, Gaussian) lists of the 3DGS tile binning refined to block x block pixel blocks; see binning.cpp.
std::vector<at::Tensor> bin_blocks(at::Tensor m2d, at::Tensor con, at::Tensor opa, at::Tensor radii,
                                      at::Tensor order, int64_t width, int64_t height, int64_t tile,
                                      int64_t block, double alpha_min);
// The visible Gaussians' ids sorted by depth, front to back, ties in index order (torch's stable argsort).
at::Tensor depth_order(at::Tensor visible, at::Tensor depths);
// EWA projection (see projection.cpp): {means2d [N, 2], conics [N, 3], depths [N], radii [N] int64, visible [N] bool}.
std::vector<at::Tensor> project_forward(at::Tensor means, at::Tensor quats, at::Tensor scales, at::Tensor cam,
                                        at::Tensor K, int64_t width, int64_t height, double near, double eps2d,
                                        double frustum_clamp);
// Its backward: {d means [N, 3], d quats [N, 4], d scales [N, 3], d cam_from_world [4, 4] (0 unless cam_grad)}.
std::vector<at::Tensor> project_backward(at::Tensor means, at::Tensor quats, at::Tensor scales, at::Tensor cam,
                                         at::Tensor K, at::Tensor g_m2d, at::Tensor g_con, at::Tensor g_depth,
                                         int64_t width, int64_t height, double near, double eps2d,
                                         double frustum_clamp, bool cam_grad);
// A superset of the Gaussians drawn in a view (see frustum.cpp): [N] bool.
at::Tensor frustum_candidates(at::Tensor means, at::Tensor scales, at::Tensor cam, at::Tensor K, int64_t width,
                              int64_t height, double near, double frustum_clamp, double eps2d);
// The photometric term (1 - lam) L1 + lam DSSIM of [H, W, C] images and, with grad, its gradient (see
// photometric.cpp): {loss [] , d loss / d x [H, W, C] (empty without grad)}; w: [H, W] or empty (= 1).
std::vector<at::Tensor> photometric_forward(at::Tensor x, at::Tensor y, at::Tensor mu_y, at::Tensor syy,
                                            at::Tensor w, at::Tensor taps, double lam, double c1, double c2,
                                            bool grad);
// One source's L_g from its kept forward warp (see warp_loss.cpp): {loss [], d loss / d depth[pix] [P] (empty
// without grad)}; depth: the rendered depth, flat [h * w].
std::vector<at::Tensor> warp_loss_forward(at::Tensor depth, at::Tensor pix, at::Tensor d_at, at::Tensor ray_src,
                                          at::Tensor origin_src, at::Tensor uv_src, at::Tensor K, double tau,
                                          double delta, double near, double eps, bool grad);
// losses.forward_splat's z-buffered forward warp of a source z-depth [H, W] (see warp_loss.cpp), float64:
// {pix [P] int64 ascending, d_at [P], the winners' destination pixel positions q [P, 2], uv_src [P, 2] float32}.
std::vector<at::Tensor> forward_warp(at::Tensor src_depth, at::Tensor ks, at::Tensor world_from_src, at::Tensor kd,
                                     at::Tensor dst_from_world, int64_t h, int64_t w, double near);
// The prior's free-space check votes of one panorama's charts for world points (see freespace.cpp):
// {supports [M] bool, contradicts [M] bool}.
std::vector<at::Tensor> free_space_votes(at::Tensor pts, at::Tensor poses, at::Tensor ks, at::Tensor near,
                                         at::Tensor far, double tol);
// L_d's depth_l1 and L_a with their gradients (see depth_terms.cpp): {loss [], d/d pred [H, W] (empty without grad)};
// {loss [], d/d depth, d/d alpha}. conf / valid: [H, W] or empty.
std::vector<at::Tensor> depth_l1_forward(at::Tensor pred, at::Tensor target, at::Tensor conf, bool grad);
std::vector<at::Tensor> anti_floater_forward(at::Tensor depth, at::Tensor alpha, at::Tensor prior, at::Tensor valid,
                                             double tau_d, double a0, double lambda_alpha, double lambda_d,
                                             bool grad);
// One Adam step of every group, applied only when all new values are finite (see adam.cpp); true when applied.
bool adam_step(std::vector<at::Tensor> params, std::vector<at::Tensor> grads, std::vector<at::Tensor> exp_avg,
               std::vector<at::Tensor> exp_avg_sq, std::vector<double> lr, std::vector<int64_t> step, double b1,
               double b2, double eps);
