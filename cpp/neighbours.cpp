#include "neighbours.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace msph {

NeighbourLists cell_list_neighbours(const double* x, std::int64_t n, int dim, double radius,
                                    const std::uint8_t* alive) {
  if (dim < 1 || dim > 3) throw std::invalid_argument("dim must be 1, 2 or 3");
  if (!(radius > 0.0)) throw std::invalid_argument("radius must be positive");
  auto is_alive = [&](std::int64_t i) { return alive == nullptr || alive[i] != 0; };

  // Bounding box and a grid of cubic cells of side `radius`: neighbours lie in the 3^d block.
  std::array<double, 3> lo{0, 0, 0}, hi{0, 0, 0};
  for (int a = 0; a < dim; ++a) {
    lo[a] = std::numeric_limits<double>::infinity();
    hi[a] = -lo[a];
  }
  for (std::int64_t i = 0; i < n; ++i)
    for (int a = 0; a < dim; ++a) {
      lo[a] = std::min(lo[a], x[i * dim + a]);
      hi[a] = std::max(hi[a], x[i * dim + a]);
    }
  std::array<std::int64_t, 3> nc{1, 1, 1};
  for (int a = 0; a < dim; ++a)
    nc[a] = n > 0 ? static_cast<std::int64_t>(std::floor((hi[a] - lo[a]) / radius)) + 1 : 1;
  const std::int64_t ncell = nc[0] * nc[1] * nc[2];
  if (ncell > 64 * std::max<std::int64_t>(n, 1) + 1024)
    throw std::invalid_argument("cell grid too large: the radius is tiny compared with the cloud");

  auto cell_coord = [&](std::int64_t i, int a) {
    auto c = static_cast<std::int64_t>(std::floor((x[i * dim + a] - lo[a]) / radius));
    return std::clamp<std::int64_t>(c, 0, nc[a] - 1);
  };
  std::vector<std::int64_t> cell_of(n);
  for (std::int64_t i = 0; i < n; ++i) {
    std::int64_t c = 0;
    for (int a = dim - 1; a >= 0; --a) c = c * nc[a] + cell_coord(i, a);
    cell_of[i] = c;
  }
  // Counting sort of particle ids by cell (serial, stable: ids ascending inside a cell).
  std::vector<std::int64_t> cell_start(ncell + 1, 0);
  for (std::int64_t i = 0; i < n; ++i)
    if (is_alive(i)) ++cell_start[cell_of[i] + 1];
  for (std::int64_t c = 0; c < ncell; ++c) cell_start[c + 1] += cell_start[c];
  std::vector<std::int32_t> sorted(cell_start[ncell]);
  {
    std::vector<std::int64_t> fill(cell_start.begin(), cell_start.end() - 1);
    for (std::int64_t i = 0; i < n; ++i)
      if (is_alive(i)) sorted[fill[cell_of[i]]++] = static_cast<std::int32_t>(i);
  }

  const double r2max = radius * radius;
  // Visits every candidate j of particle i; f(j) is called for each neighbour.
  auto for_each_neighbour = [&](std::int64_t i, auto&& f) {
    std::array<std::int64_t, 3> ci{0, 0, 0};
    for (int a = 0; a < dim; ++a) ci[a] = cell_coord(i, a);
    const std::int64_t r1 = dim > 1 ? 1 : 0, r2 = dim > 2 ? 1 : 0;
    for (std::int64_t d2 = -r2; d2 <= r2; ++d2)
      for (std::int64_t d1 = -r1; d1 <= r1; ++d1)
        for (std::int64_t d0 = -1; d0 <= 1; ++d0) {
          const std::int64_t c0 = ci[0] + d0, c1 = ci[1] + d1, c2 = ci[2] + d2;
          if (c0 < 0 || c0 >= nc[0] || c1 < 0 || c1 >= nc[1] || c2 < 0 || c2 >= nc[2]) continue;
          const std::int64_t c = (c2 * nc[1] + c1) * nc[0] + c0;
          for (std::int64_t s = cell_start[c]; s < cell_start[c + 1]; ++s) {
            const std::int32_t j = sorted[s];
            double r2 = 0.0;
            for (int a = 0; a < dim; ++a) {
              const double d = x[j * dim + a] - x[i * dim + a];
              r2 += d * d;
            }
            if (r2 < r2max) f(j);
          }
        }
  };

  NeighbourLists out;
  out.offsets.assign(n + 1, 0);
#pragma omp parallel for schedule(static)
  for (std::int64_t i = 0; i < n; ++i) {
    if (!is_alive(i)) continue;
    std::int64_t count = 0;
    for_each_neighbour(i, [&](std::int32_t) { ++count; });
    out.offsets[i + 1] = count;
  }
  for (std::int64_t i = 0; i < n; ++i) out.offsets[i + 1] += out.offsets[i];
  out.indices.resize(out.offsets[n]);
#pragma omp parallel for schedule(static)
  for (std::int64_t i = 0; i < n; ++i) {
    if (!is_alive(i)) continue;
    std::int64_t k = out.offsets[i];
    for_each_neighbour(i, [&](std::int32_t j) { out.indices[k++] = j; });
    std::sort(out.indices.begin() + out.offsets[i], out.indices.begin() + out.offsets[i + 1]);
  }
  return out;
}

}  // namespace msph
