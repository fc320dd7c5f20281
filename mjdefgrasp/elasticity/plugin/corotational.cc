// Copyright 2026 The mjdefgrasp Authors.
// Licensed under the Apache License, Version 2.0.
//
// mjdefgrasp.corotational: linear co-rotational elasticity for 3D MuJoCo flexes.
//
// Per element, psi(F) = mu |F - R|^2 + lambda/2 tr(R^T F - I)^2 with R the proper rotation of the
// polar decomposition of F (inversion safe), so P = 2 mu (F - R) + lambda tr(R^T F - I) R.
//
// MuJoCo's native 3D flex elasticity (Saint Venant-Kirchhoff) is integrated implicitly by the
// discrete integrator. When the flex also carries native elasticity with the same young/poisson,
// this plugin adds only the explicit difference f_corot - f_StVK: the total passive force is then
// the co-rotational one, while the implicit StVK tangent keeps the step stable (the difference's
// stiffness grows with strain, not with E). Without native elasticity the full co-rotational
// force is added explicitly, which is only stable for small time steps at large E.
//
// Rayleigh damping is left to MuJoCo (implicit, StVK tangent): see ../README.md.
//
// Cost: R comes from a few Newton steps on SO(3) warm-started from the element's rotation of the
// previous evaluation (kept per mjData in the plugin data, not in mjData.plugin_state: it only
// changes how fast R converges, not the converged value), with an exact eigen-decomposition
// fallback when the warm start is outside Newton's basin (first evaluation, large jumps,
// degenerate or flipped-degenerate elements).

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <new>
#include <string>
#include <vector>

#include <mujoco/mujoco.h>

namespace {

constexpr char kPluginName[] = "mjdefgrasp.corotational";
constexpr const char* kAttributes[] = {"flex", "young", "poisson"};
constexpr int kNumAttributes = sizeof(kAttributes) / sizeof(kAttributes[0]);

// Jacobi sweeps: quadratic convergence reaches machine precision in 4-6 sweeps for 3x3.
constexpr int kMaxJacobiSweeps = 32;
// Relative size of off-diagonal mass at which a Jacobi sweep stops.
constexpr double kJacobiTolerance = 1e-30;
// Singular values below this fraction of the largest are treated as zero in the polar factor.
constexpr double kCollapseTolerance = 1e-12;
// Newton on SO(3): a warm start a time step old converges in 1-3 steps (quadratically).
constexpr int kMaxNewtonIterations = 6;
// Rotation step [rad] below which Newton stops: the remaining error is ~ its square (~1e-18).
constexpr double kNewtonTolerance = 1e-9;
// Newton steps longer than this [rad] mean the warm start is far from R: use the exact method.
constexpr double kMaxNewtonStep = 0.5;
// The Newton metric tr(S) I - sym(S) (eigenvalues s_i + s_j at R) must be positive definite with
// det above this fraction of (trace / 3)^3; otherwise R is (nearly) ambiguous: exact method.
constexpr double kMinNewtonCurvature = 1e-6;

struct Corotational {
  int flex = -1;
  double mu = 0;
  double lambda = 0;
  bool subtract_native = false;  // native StVK present on this flex
  int vertadr = 0;
  int nvert = 0;
  int nelem = 0;
  std::vector<int> elem;          // (nelem, 4), flex-local vertex ids
  std::vector<double> dminv;      // (nelem, 3, 3) Dm^-1 [1/m], row major
  std::vector<double> vol_dminv;  // (nelem, 3, 3) V Dm^-1 [m^2]: forces are -P (V Dm^-1)^T
  // Vertex v's slide joints along its kinematic chain (the flexcomp case) are
  // slide_jnt[slide_start[v] .. slide_start[v + 1]); the generalized force of each is the
  // joint's world axis dotted with the vertex force. Vertices whose chain holds other joint
  // types use mj_applyFT on their body instead.
  std::vector<int> slide_start;   // (nvert + 1,)
  std::vector<int> slide_jnt;
  std::vector<int> slide_dof;
  std::vector<int> generic_vert;  // vertices using mj_applyFT
  std::vector<double> force;      // (nvert, 3) scratch [N]
  // Per element: R of the last evaluation as a unit quaternion (w, x, y, z), the warm start.
  std::vector<double> quat;       // (nelem, 4)
  // Diagnostics: compute() calls, elements evaluated, how many of those needed the exact
  // fallback, Newton steps taken, and the wall time spent in compute() [s].
  long long calls = 0;
  long long evaluations = 0;
  long long fallbacks = 0;
  long long newton_iterations = 0;
  double seconds = 0;

  void ResetWarmStart() {
    for (int e = 0; e < nelem; ++e) {
      quat[4 * e] = 1.0;
      quat[4 * e + 1] = quat[4 * e + 2] = quat[4 * e + 3] = 0.0;
    }
  }
};

// A = V diag(w) V^T for symmetric A (row major), cyclic Jacobi.
void SymmetricEigen3(const double a_in[9], double w[3], double v[9]) {
  double a[3][3];
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      a[i][j] = a_in[3 * i + j];
      v[3 * i + j] = (i == j) ? 1.0 : 0.0;
    }
  }
  for (int sweep = 0; sweep < kMaxJacobiSweeps; ++sweep) {
    double off = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
    double diag = a[0][0] * a[0][0] + a[1][1] * a[1][1] + a[2][2] * a[2][2];
    if (off <= kJacobiTolerance * diag) {
      break;
    }
    for (int p = 0; p < 2; ++p) {
      for (int q = p + 1; q < 3; ++q) {
        double apq = a[p][q];
        if (apq == 0.0) {
          continue;
        }
        double theta = (a[q][q] - a[p][p]) / (2.0 * apq);
        double t = (theta >= 0 ? 1.0 : -1.0) / (std::fabs(theta) + std::sqrt(theta * theta + 1.0));
        double c = 1.0 / std::sqrt(t * t + 1.0);
        double s = t * c;
        for (int k = 0; k < 3; ++k) {
          double akp = a[k][p], akq = a[k][q];
          a[k][p] = c * akp - s * akq;
          a[k][q] = s * akp + c * akq;
        }
        for (int k = 0; k < 3; ++k) {
          double apk = a[p][k], aqk = a[q][k];
          a[p][k] = c * apk - s * aqk;
          a[q][k] = s * apk + c * aqk;
        }
        for (int k = 0; k < 3; ++k) {
          double vkp = v[3 * k + p], vkq = v[3 * k + q];
          v[3 * k + p] = c * vkp - s * vkq;
          v[3 * k + q] = s * vkp + c * vkq;
        }
      }
    }
  }
  for (int i = 0; i < 3; ++i) {
    w[i] = a[i][i];
  }
}

// Proper rotation R of the inversion-safe polar decomposition F = R S (row major): with
// F = U diag(s) V^T and s sorted descending, U and V are made proper rotations by flipping the
// sign of the smallest singular value if det F < 0 (Irving et al. 2004). R maximizes tr(R^T F)
// over SO(3).
void PolarRotation(const double f[9], double r[9]) {
  double ftf[9];
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      ftf[3 * i + j] = f[i] * f[j] + f[3 + i] * f[3 + j] + f[6 + i] * f[6 + j];
    }
  }
  double w[3], ev[9];
  SymmetricEigen3(ftf, w, ev);

  // order columns of V by descending eigenvalue
  int order[3] = {0, 1, 2};
  std::sort(order, order + 3, [&w](int i, int j) { return w[i] > w[j]; });
  double v[3][3];  // v[k] = k-th right singular vector
  for (int k = 0; k < 3; ++k) {
    for (int i = 0; i < 3; ++i) {
      v[k][i] = ev[3 * i + order[k]];
    }
  }
  // proper V: v2 = v0 x v1
  v[2][0] = v[0][1] * v[1][2] - v[0][2] * v[1][1];
  v[2][1] = v[0][2] * v[1][0] - v[0][0] * v[1][2];
  v[2][2] = v[0][0] * v[1][1] - v[0][1] * v[1][0];

  double u[3][3];
  auto apply = [f](const double x[3], double y[3]) {
    for (int i = 0; i < 3; ++i) {
      y[i] = f[3 * i] * x[0] + f[3 * i + 1] * x[1] + f[3 * i + 2] * x[2];
    }
  };
  apply(v[0], u[0]);
  double n0 = mju_norm3(u[0]);
  if (n0 <= 0.0) {
    // F = 0: every rotation is a polar factor; pick the identity
    for (int i = 0; i < 9; ++i) {
      r[i] = (i % 4 == 0) ? 1.0 : 0.0;
    }
    return;
  }
  mju_scl3(u[0], u[0], 1.0 / n0);
  apply(v[1], u[1]);
  mju_addToScl3(u[1], u[0], -mju_dot3(u[0], u[1]));
  double n1 = mju_norm3(u[1]);
  if (n1 <= kCollapseTolerance * n0) {
    // rank one: any unit vector orthogonal to u0 completes the frame
    double axis[3] = {0, 0, 0};
    int k = std::fabs(u[0][0]) < std::fabs(u[0][1]) ? 0 : 1;
    k = std::fabs(u[0][k]) < std::fabs(u[0][2]) ? k : 2;
    axis[k] = 1.0;
    mju_cross(u[1], u[0], axis);
    n1 = mju_norm3(u[1]);
  }
  mju_scl3(u[1], u[1], 1.0 / n1);
  mju_cross(u[2], u[0], u[1]);

  // R = U V^T = sum_k u_k v_k^T
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      r[3 * i + j] = u[0][i] * v[0][j] + u[1][i] * v[1][j] + u[2][i] * v[2][j];
    }
  }
}

// r = the rotation of unit quaternion q = (w, x, y, z), row major.
inline void QuatToMat(const double q[4], double r[9]) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  const double x2 = x + x, y2 = y + y, z2 = z + z;
  const double xx = x * x2, yy = y * y2, zz = z * z2;
  const double xy = x * y2, xz = x * z2, yz = y * z2;
  const double wx = w * x2, wy = w * y2, wz = w * z2;
  r[0] = 1.0 - yy - zz;
  r[1] = xy - wz;
  r[2] = xz + wy;
  r[3] = xy + wz;
  r[4] = 1.0 - xx - zz;
  r[5] = yz - wx;
  r[6] = xz - wy;
  r[7] = yz + wx;
  r[8] = 1.0 - xx - yy;
}

// Refines the rotation q (unit quaternion, warm start) to the maximizer R of tr(R^T F) over SO(3),
// which is the inversion-safe polar rotation computed by PolarRotation. Writes R to r and returns
// true on convergence; returns false (q unusable) if the start is outside Newton's basin.
//
// With S = R^T F, f(w) = tr((R exp(w^))^T F) has gradient g = (S32 - S23, S13 - S31, S21 - S12)
// and Hessian sym(S) - tr(S) I at w = 0, so the Newton step solves (tr(S) I - sym(S)) w = g.
// At the maximum that matrix has eigenvalues s_i + s_j (signed singular values), positive
// definite exactly there among the stationary points, which is how a converged saddle is told
// from the maximum. The update q <- normalize(q (1, w/2)) agrees with exp(w^) to second order,
// which keeps the convergence quadratic. Adds the Newton steps taken to *iterations.
inline bool NewtonPolarRotation(const double f[9], double q[4], double r[9], long long* iterations) {
  for (int it = 0; it < kMaxNewtonIterations; ++it) {
    ++*iterations;
    QuatToMat(q, r);
    double s[9];  // S = R^T F
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) {
        s[3 * i + j] = r[i] * f[j] + r[3 + i] * f[3 + j] + r[6 + i] * f[6 + j];
      }
    }
    const double g0 = s[7] - s[5], g1 = s[2] - s[6], g2 = s[3] - s[1];
    const double tr = s[0] + s[4] + s[8];
    // A = tr(S) I - sym(S)
    const double a00 = tr - s[0], a11 = tr - s[4], a22 = tr - s[8];
    const double a01 = -0.5 * (s[1] + s[3]), a02 = -0.5 * (s[2] + s[6]),
                 a12 = -0.5 * (s[5] + s[7]);
    const double c00 = a11 * a22 - a12 * a12, c01 = a02 * a12 - a01 * a22,
                 c02 = a01 * a12 - a02 * a11, c11 = a00 * a22 - a02 * a02,
                 c12 = a01 * a02 - a00 * a12, c22 = a00 * a11 - a01 * a01;
    const double det = a00 * c00 + a01 * c01 + a02 * c02;
    const double mean = (a00 + a11 + a22) / 3.0;
    if (!(a00 > 0 && c22 > 0 && mean > 0 && det > kMinNewtonCurvature * mean * mean * mean)) {
      return false;
    }
    const double w0 = (c00 * g0 + c01 * g1 + c02 * g2) / det;
    const double w1 = (c01 * g0 + c11 * g1 + c12 * g2) / det;
    const double w2 = (c02 * g0 + c12 * g1 + c22 * g2) / det;
    const double step2 = w0 * w0 + w1 * w1 + w2 * w2;
    if (!(step2 <= kMaxNewtonStep * kMaxNewtonStep)) {
      return false;  // also catches NaN
    }
    // q <- q (1, w/2), normalized
    const double u0 = 0.5 * w0, u1 = 0.5 * w1, u2 = 0.5 * w2;
    const double qw = q[0], qx = q[1], qy = q[2], qz = q[3];
    double nw = qw - (qx * u0 + qy * u1 + qz * u2);
    double nx = qw * u0 + qx + (qy * u2 - qz * u1);
    double ny = qw * u1 + qy + (qz * u0 - qx * u2);
    double nz = qw * u2 + qz + (qx * u1 - qy * u0);
    const double inv = 1.0 / std::sqrt(nw * nw + nx * nx + ny * ny + nz * nz);
    q[0] = nw * inv;
    q[1] = nx * inv;
    q[2] = ny * inv;
    q[3] = nz * inv;
    if (step2 <= kNewtonTolerance * kNewtonTolerance) {
      QuatToMat(q, r);
      return true;
    }
  }
  return false;
}

// inv = a^-1 for row-major a with determinant det (cofactors).
void Inverse3(const double a[9], double det, double inv[9]) {
  inv[0] = (a[4] * a[8] - a[5] * a[7]) / det;
  inv[1] = (a[2] * a[7] - a[1] * a[8]) / det;
  inv[2] = (a[1] * a[5] - a[2] * a[4]) / det;
  inv[3] = (a[5] * a[6] - a[3] * a[8]) / det;
  inv[4] = (a[0] * a[8] - a[2] * a[6]) / det;
  inv[5] = (a[2] * a[3] - a[0] * a[5]) / det;
  inv[6] = (a[3] * a[7] - a[4] * a[6]) / det;
  inv[7] = (a[1] * a[6] - a[0] * a[7]) / det;
  inv[8] = (a[0] * a[4] - a[1] * a[3]) / det;
}

bool ParseNumber(const char* text, double* value) {
  if (!text || !text[0]) {
    return false;
  }
  char* end = nullptr;
  *value = std::strtod(text, &end);
  while (end && *end == ' ') {
    ++end;
  }
  return end && *end == '\0' && std::isfinite(*value);
}

// Reference (qpos0) vertex positions of flex f, as MuJoCo's own elasticity uses them.
void ReferenceVertex(const mjModel* m, int f, int v, double x[3]) {
  const double* size = m->flex_size + 3 * f;
  const double* v0 = m->flex_vert0 + 3 * (m->flex_vertadr[f] + v);
  for (int i = 0; i < 3; ++i) {
    x[i] = 2.0 * size[i] * v0[i];
  }
}

Corotational* Create(const mjModel* m, int instance) {
  const char* flex_name = mj_getPluginConfig(m, instance, "flex");
  if (!flex_name || !flex_name[0]) {
    mju_warning("%s: config 'flex' (the flex name) is required", kPluginName);
    return nullptr;
  }
  int f = mj_name2id(m, mjOBJ_FLEX, flex_name);
  if (f < 0) {
    mju_warning("%s: no flex named '%s'", kPluginName, flex_name);
    return nullptr;
  }
  if (m->flex_dim[f] != 3 || m->flex_interp[f] != 0) {
    mju_warning("%s: flex '%s' must be 3D with per-vertex dofs", kPluginName, flex_name);
    return nullptr;
  }
  double young, poisson;
  if (!ParseNumber(mj_getPluginConfig(m, instance, "young"), &young) || young <= 0) {
    mju_warning("%s: config 'young' must be a positive number [Pa]", kPluginName);
    return nullptr;
  }
  if (!ParseNumber(mj_getPluginConfig(m, instance, "poisson"), &poisson) || poisson < 0 ||
      poisson >= 0.5) {
    mju_warning("%s: config 'poisson' must be in [0, 0.5)", kPluginName);
    return nullptr;
  }

  Corotational* c = new (std::nothrow) Corotational;
  if (!c) {
    return nullptr;
  }
  c->flex = f;
  c->mu = young / (2.0 * (1.0 + poisson));
  c->lambda = young * poisson / ((1.0 + poisson) * (1.0 - 2.0 * poisson));
  c->vertadr = m->flex_vertadr[f];
  c->nvert = m->flex_vertnum[f];
  c->nelem = m->flex_elemnum[f];

  // native StVK is present iff the compiler produced nonzero element stiffness data
  int sadr = m->flex_stiffnessadr[f];
  if (sadr >= 0) {
    int send = (f + 1 < m->nflex && m->flex_stiffnessadr[f + 1] >= 0) ? m->flex_stiffnessadr[f + 1]
                                                                        : m->nflexstiffness;
    for (int i = sadr; i < send; ++i) {
      if (m->flex_stiffness[i] != 0) {
        c->subtract_native = true;
        break;
      }
    }
  }

  c->elem.resize(4 * c->nelem);
  c->dminv.resize(9 * c->nelem);
  c->vol_dminv.resize(9 * c->nelem);
  const int* elem = m->flex_elem + m->flex_elemdataadr[f];
  for (int e = 0; e < c->nelem; ++e) {
    double x[4][3];
    for (int k = 0; k < 4; ++k) {
      c->elem[4 * e + k] = elem[4 * e + k];
      ReferenceVertex(m, f, elem[4 * e + k], x[k]);
    }
    double dm[9];  // columns x_k - x_0
    for (int k = 0; k < 3; ++k) {
      for (int i = 0; i < 3; ++i) {
        dm[3 * i + k] = x[k + 1][i] - x[0][i];
      }
    }
    double det = dm[0] * (dm[4] * dm[8] - dm[5] * dm[7]) - dm[1] * (dm[3] * dm[8] - dm[5] * dm[6]) +
                 dm[2] * (dm[3] * dm[7] - dm[4] * dm[6]);
    // F = Ds Dm^-1 does not depend on the element's vertex order, so either orientation works
    // (flexcomp grids come out negatively oriented); only a flat element is unusable.
    if (!(std::fabs(det) > 0)) {
      mju_warning("%s: element %d of flex '%s' is degenerate in qpos0", kPluginName, e, flex_name);
      delete c;
      return nullptr;
    }
    const double volume = std::fabs(det) / 6.0;
    double* inv = c->dminv.data() + 9 * e;
    Inverse3(dm, det, inv);
    for (int i = 0; i < 9; ++i) {
      c->vol_dminv[9 * e + i] = volume * inv[i];
    }
  }

  c->slide_start.assign(c->nvert + 1, 0);
  for (int v = 0; v < c->nvert; ++v) {
    int body = m->flex_vertbodyid[c->vertadr + v];
    bool generic = false;
    int first = static_cast<int>(c->slide_jnt.size());
    for (int b = body; b > 0; b = m->body_parentid[b]) {
      for (int j = m->body_jntadr[b]; j >= 0 && j < m->body_jntadr[b] + m->body_jntnum[b]; ++j) {
        if (m->jnt_type[j] == mjJNT_SLIDE) {
          c->slide_jnt.push_back(j);
          c->slide_dof.push_back(m->jnt_dofadr[j]);
        } else {
          generic = true;
        }
      }
    }
    if (generic) {
      c->slide_jnt.resize(first);
      c->slide_dof.resize(first);
      c->generic_vert.push_back(v);
    }
    c->slide_start[v + 1] = static_cast<int>(c->slide_jnt.size());
  }
  c->force.assign(3 * c->nvert, 0.0);
  c->quat.resize(4 * c->nelem);
  c->ResetWarmStart();
  return c;
}

void Compute(const mjModel* m, mjData* d, Corotational* c) {
  const auto start = std::chrono::steady_clock::now();
  const double mu = c->mu, lambda = c->lambda;
  const double* xpos = d->flexvert_xpos + 3 * c->vertadr;
  std::fill(c->force.begin(), c->force.end(), 0.0);
  double* force = c->force.data();
  const int* elem = c->elem.data();
  const double* dminv_all = c->dminv.data();
  const double* vol_dminv_all = c->vol_dminv.data();
  double* quat_all = c->quat.data();
  long long fallbacks = 0;
  long long newton_iterations = 0;

  for (int e = 0; e < c->nelem; ++e) {
    const int* el = elem + 4 * e;
    const double* x0 = xpos + 3 * el[0];
    double ds[9];  // columns x_k - x_0
    for (int k = 0; k < 3; ++k) {
      const double* xk = xpos + 3 * el[k + 1];
      for (int i = 0; i < 3; ++i) {
        ds[3 * i + k] = xk[i] - x0[i];
      }
    }
    const double* dminv = dminv_all + 9 * e;
    double fg[9];  // F = Ds Dm^-1
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) {
        fg[3 * i + j] =
            ds[3 * i] * dminv[j] + ds[3 * i + 1] * dminv[3 + j] + ds[3 * i + 2] * dminv[6 + j];
      }
    }

    double r[9];
    double* quat = quat_all + 4 * e;
    if (!NewtonPolarRotation(fg, quat, r, &newton_iterations)) {
      PolarRotation(fg, r);
      mju_mat2Quat(quat, r);
      ++fallbacks;
    }
    double tr_rtf = 0;
    for (int i = 0; i < 9; ++i) {
      tr_rtf += r[i] * fg[i];
    }
    double p[9];
    for (int i = 0; i < 9; ++i) {
      p[i] = 2.0 * mu * (fg[i] - r[i]) + lambda * (tr_rtf - 3.0) * r[i];
    }

    if (c->subtract_native) {
      // StVK: P = F (2 mu E + lambda tr(E) I), E = (F^T F - I) / 2
      double stress[9];  // 2 mu E + lambda tr(E) I, symmetric
      for (int i = 0; i < 3; ++i) {
        for (int j = i; j < 3; ++j) {
          double ftf = fg[i] * fg[j] + fg[3 + i] * fg[3 + j] + fg[6 + i] * fg[6 + j];
          stress[3 * i + j] = stress[3 * j + i] = mu * (ftf - (i == j ? 1.0 : 0.0));
        }
      }
      const double lambda_tr_e = 0.5 * lambda * (stress[0] + stress[4] + stress[8]) / mu;
      for (int i = 0; i < 3; ++i) {
        stress[4 * i] += lambda_tr_e;
      }
      for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) {
          p[3 * i + j] -= fg[3 * i] * stress[j] + fg[3 * i + 1] * stress[3 + j] +
                          fg[3 * i + 2] * stress[6 + j];
        }
      }
    }

    // forces on vertices 1..3: columns of -P (V Dm^-1)^T; vertex 0 balances them
    const double* b = vol_dminv_all + 9 * e;
    double f0[3] = {0, 0, 0};
    for (int k = 0; k < 3; ++k) {
      double* fk = force + 3 * el[k + 1];
      for (int i = 0; i < 3; ++i) {
        double value = -(p[3 * i] * b[3 * k] + p[3 * i + 1] * b[3 * k + 1] +
                         p[3 * i + 2] * b[3 * k + 2]);
        fk[i] += value;
        f0[i] -= value;
      }
    }
    double* fv0 = force + 3 * el[0];
    fv0[0] += f0[0];
    fv0[1] += f0[1];
    fv0[2] += f0[2];
  }
  c->evaluations += c->nelem;
  c->fallbacks += fallbacks;
  c->newton_iterations += newton_iterations;

  const int* slide_start = c->slide_start.data();
  const int* slide_jnt = c->slide_jnt.data();
  const int* slide_dof = c->slide_dof.data();
  for (int v = 0; v < c->nvert; ++v) {
    const double* fv = force + 3 * v;
    for (int s = slide_start[v]; s < slide_start[v + 1]; ++s) {
      d->qfrc_passive[slide_dof[s]] += mju_dot3(d->xaxis + 3 * slide_jnt[s], fv);
    }
  }
  for (int v : c->generic_vert) {
    const double torque[3] = {0, 0, 0};
    mj_applyFT(m, d, force + 3 * v, torque, xpos + 3 * v, m->flex_vertbodyid[c->vertadr + v],
               d->qfrc_passive);
  }
  ++c->calls;
  c->seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

Corotational* Get(const mjData* d, int instance) {
  return reinterpret_cast<Corotational*>(d->plugin_data[instance]);
}

void RegisterPlugin() {
  mjpPlugin plugin;
  mjp_defaultPlugin(&plugin);
  plugin.name = kPluginName;
  plugin.capabilityflags |= mjPLUGIN_PASSIVE;
  plugin.nattribute = kNumAttributes;
  plugin.attributes = kAttributes;
  plugin.nstate = +[](const mjModel* m, int instance) { return 0; };
  plugin.init = +[](const mjModel* m, mjData* d, int instance) {
    Corotational* c = Create(m, instance);
    if (!c) {
      return -1;
    }
    d->plugin_data[instance] = reinterpret_cast<uintptr_t>(c);
    return 0;
  };
  plugin.destroy = +[](mjData* d, int instance) {
    delete Get(d, instance);
    d->plugin_data[instance] = 0;
  };
  plugin.copy = +[](mjData* dest, const mjModel* m, const mjData* src, int instance) {
    const Corotational* c = Get(src, instance);
    dest->plugin_data[instance] =
        reinterpret_cast<uintptr_t>(c ? new (std::nothrow) Corotational(*c) : nullptr);
  };
  plugin.reset = +[](const mjModel* m, mjtNum* plugin_state, void* plugin_data, int instance) {
    // mj_resetData passes the value of d->plugin_data[instance]
    Corotational* c = reinterpret_cast<Corotational*>(plugin_data);
    if (c) {
      c->ResetWarmStart();
    }
  };
  plugin.compute = +[](const mjModel* m, mjData* d, int instance, int capability_bit) {
    if (!(capability_bit & mjPLUGIN_PASSIVE)) {
      return;
    }
    Corotational* c = Get(d, instance);
    if (c) {
      Compute(m, d, c);
    }
  };
  mjp_registerPlugin(&plugin);
}

}  // namespace

// The header version this library was compiled against; the Python loader refuses a library
// whose version differs from the running MuJoCo (mjModel's layout is version specific).
extern "C" __attribute__((visibility("default"))) int mjdefgrasp_corotational_header_version() {
  return mjVERSION_HEADER;
}

// Diagnostics for tests and benchmarks, of the instance whose mjData.plugin_data entry is `data`:
// compute() calls, elements evaluated, exact fallbacks among them, Newton steps taken (rejected
// attempts included), seconds in compute().
// Returns 0, or -1 if `data` is 0 (instance failed to initialize).
extern "C" __attribute__((visibility("default"))) int mjdefgrasp_corotational_stats(
    uintptr_t data, long long* calls, long long* evaluations, long long* fallbacks,
    long long* newton_iterations, double* seconds) {
  const Corotational* c = reinterpret_cast<const Corotational*>(data);
  if (!c) {
    return -1;
  }
  *calls = c->calls;
  *evaluations = c->evaluations;
  *fallbacks = c->fallbacks;
  *newton_iterations = c->newton_iterations;
  *seconds = c->seconds;
  return 0;
}

mjPLUGIN_LIB_INIT(mjdefgrasp_corotational) {
  // A mismatched MuJoCo would read mjModel fields at the wrong offsets: do not register.
  if (mj_version() != mjVERSION_HEADER) {
    return;
  }
  RegisterPlugin();
}
