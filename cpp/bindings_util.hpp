// Helpers shared by the binding files: input array types and numpy outputs owned by a capsule.
#pragma once

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <algorithm>
#include <cstdint>
#include <initializer_list>
#include <vector>

namespace msph_bind {
namespace nb = nanobind;

template <class T>
using In1 = nb::ndarray<const T, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
template <class T>
using In2 = nb::ndarray<const T, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
template <class T>
using Out = nb::ndarray<nb::numpy, T>;

template <class T>
Out<T> to_numpy(const T* src, std::size_t count, std::initializer_list<std::size_t> shape) {
  T* data = new T[std::max<std::size_t>(count, 1)];
  std::copy(src, src + count, data);
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<T*>(p); });
  return Out<T>(data, shape, owner);
}
template <class T>
Out<T> to_numpy(const std::vector<T>& v) {
  return to_numpy(v.data(), v.size(), {v.size()});
}
template <class T>
Out<T> empty(std::size_t rows, std::size_t cols, T** data) {
  *data = new T[std::max<std::size_t>(rows * std::max<std::size_t>(cols, 1), 1)];
  nb::capsule owner(*data, [](void* p) noexcept { delete[] static_cast<T*>(p); });
  return cols == 0 ? Out<T>(*data, {rows}, owner) : Out<T>(*data, {rows, cols}, owner);
}

}  // namespace msph_bind
