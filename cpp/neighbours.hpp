// Fixed-radius neighbour search with a cell-linked list (PHYSICS.md §7).
//
// All particles j with |x_j - x_i| < radius, the particle itself included, in CSR form
// (offsets[i] .. offsets[i+1]). Each list is sorted by particle id, so the result -- and every
// sum over neighbours built on it -- does not depend on the number of OpenMP threads.
#pragma once

#include <cstdint>
#include <vector>

namespace msph {

struct NeighbourLists {
  std::vector<std::int64_t> offsets;  // size n + 1
  std::vector<std::int32_t> indices;  // size offsets[n]
};

// points: n x dim, row-major. alive: n flags (nullptr = all alive); dead particles get empty
// lists and appear in no list. Cost O(n) for bounded density.
NeighbourLists cell_list_neighbours(const double* points, std::int64_t n, int dim, double radius,
                                    const std::uint8_t* alive = nullptr);

}  // namespace msph
