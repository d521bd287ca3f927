// Smoothing kernels W(r, h) with analytic radial derivatives (PHYSICS.md §7, eq. 4).
//
// Every kernel is written as W(r, h) = sigma_d(h) * w(q), q = r / h, with compact support
// q < support(). The MSPH systems need W, its gradient and its Hessian with respect to the
// neighbour position; for a radial function these follow from three scalars:
//     grad W = (W'(r) / r) * dx,
//     Hess W = (W'' - W'/r) * dx dx^T / r^2 + (W'/r) * I,
// so `evaluate` returns {W, W'/r, W''}, finite at r = 0 (where W'/r -> W''(0)).
#pragma once

#include <cmath>
#include <numbers>
#include <stdexcept>

namespace msph {

enum class Kernel : int { CubicSpline = 0, WendlandC2 = 1, QuinticSpline = 2 };

struct KernelValue {
  double w;     // W(r)
  double dw_r;  // W'(r) / r
  double d2w;   // W''(r)
};

// Support radius in units of h.
inline double support(Kernel k) { return k == Kernel::QuinticSpline ? 3.0 : 2.0; }

// Normalisation sigma_d such that the integral of W over R^d is 1.
inline double sigma(Kernel k, int dim, double h) {
  constexpr double pi = std::numbers::pi;
  const double hd = dim == 1 ? h : (dim == 2 ? h * h : h * h * h);
  switch (k) {
    case Kernel::CubicSpline:  // Monaghan & Lattanzio (1985) M4 spline
      return (dim == 1 ? 2.0 / 3.0 : dim == 2 ? 10.0 / (7.0 * pi) : 1.0 / pi) / hd;
    case Kernel::WendlandC2:  // Wendland (1995); 1-D uses the C2 function psi_{2,1}
      return (dim == 1 ? 5.0 / 8.0 : dim == 2 ? 7.0 / (4.0 * pi) : 21.0 / (16.0 * pi)) / hd;
    case Kernel::QuinticSpline:  // Morris (1996) M6 spline
      return (dim == 1 ? 1.0 / 120.0 : dim == 2 ? 7.0 / (478.0 * pi) : 1.0 / (120.0 * pi)) / hd;
  }
  throw std::invalid_argument("unknown kernel");
}

// W, W'/r and W'' at distance r (r >= 0).
inline KernelValue evaluate(Kernel k, int dim, double r, double h) {
  const double s = sigma(k, dim, h);
  const double q = r / h;
  const double ih2 = 1.0 / (h * h);
  KernelValue v{0.0, 0.0, 0.0};
  switch (k) {
    case Kernel::CubicSpline:
      if (q < 1.0) {
        v.w = s * (1.0 - 1.5 * q * q + 0.75 * q * q * q);
        v.dw_r = s * (-3.0 + 2.25 * q) * ih2;
        v.d2w = s * (-3.0 + 4.5 * q) * ih2;
      } else if (q < 2.0) {
        const double a = 2.0 - q;
        v.w = s * 0.25 * a * a * a;
        v.dw_r = s * (-0.75 * a * a / q) * ih2;
        v.d2w = s * 1.5 * a * ih2;
      }
      break;
    case Kernel::WendlandC2:
      if (q < 2.0) {
        const double a = 1.0 - 0.5 * q;
        if (dim == 1) {  // (1 - q/2)^3 (1.5 q + 1)
          v.w = s * a * a * a * (1.5 * q + 1.0);
          v.dw_r = s * (-3.0 * a * a) * ih2;
          v.d2w = s * (-3.0 * a * (1.0 - 1.5 * q)) * ih2;
        } else {  // (1 - q/2)^4 (2 q + 1)
          v.w = s * a * a * a * a * (2.0 * q + 1.0);
          v.dw_r = s * (-5.0 * a * a * a) * ih2;
          v.d2w = s * (-5.0 * a * a * (1.0 - 2.0 * q)) * ih2;
        }
      }
      break;
    case Kernel::QuinticSpline:
      if (q < 3.0) {
        // w = (3-q)^5 - 6 (2-q)^5 + 15 (1-q)^5, each term only where its base is positive.
        const double a = 3.0 - q, b = 2.0 - q, c = 1.0 - q;
        double w = a * a * a * a * a, d1 = -5.0 * a * a * a * a, d2 = 20.0 * a * a * a;
        if (b > 0.0) {
          w -= 6.0 * b * b * b * b * b;
          d1 += 30.0 * b * b * b * b;
          d2 -= 120.0 * b * b * b;
        }
        if (c > 0.0) {
          w += 15.0 * c * c * c * c * c;
          d1 -= 75.0 * c * c * c * c;
          d2 += 300.0 * c * c * c;
        }
        v.w = s * w;
        // For q < 1 the polynomial d1/q = -120 + 120 q^2 - 50 q^3 avoids cancellation at q -> 0.
        const double d1_q = c > 0.0 ? -120.0 + 120.0 * q * q - 50.0 * q * q * q : d1 / q;
        v.dw_r = s * d1_q * ih2;
        v.d2w = s * d2 * ih2;
      }
      break;
  }
  return v;
}

}  // namespace msph
