// Lane helpers of the CPU tile kernels (raster_cpu_forward.cpp, raster_cpu_backward.cpp): the
// few data movements that g++ does not vectorise from plain loops (lane flags to a bit mask,
// sums of 16 lane vectors, list slots to and from a row's lanes). Only data movement lives here;
// the per-pair maths is gauss_math.h's, in `#pragma omp simd` loops. With AVX-512 each helper is
// a handful of instructions; without it, the same as plain loops.
#pragma once

#include <cstdint>
#if defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace hlc_raster_cpu {
namespace lanes {

constexpr int L = 16;

inline int popcount(uint32_t m) { return __builtin_popcount(m); }
// bits lo..hi (inclusive), 0 <= lo <= hi <= 15
inline uint32_t bit_range(int lo, int hi) { return (2u << hi) - (1u << lo); }

// The lanes of a row whose int flag is nonzero, as a bit mask.
inline uint32_t lane_bits(const int32_t* flags) {
#if defined(__AVX512F__)
  const __m512i v = _mm512_loadu_si512(flags);
  return _mm512_test_epi32_mask(v, v);
#else
  uint32_t m = 0;
  for (int l = 0; l < L; ++l) m |= static_cast<uint32_t>(flags[l] != 0) << l;
  return m;
#endif
}

// sums[j] = the sum of the 16 lanes of v + 16 j, j < 16, always in the same order (with AVX-512 a
// transposing tree: 45 vector operations instead of 16 horizontal sums).
inline void lane_sums16(const float* v, float* sums) {
#if defined(__AVX512F__)
  __m512 t[8], u[4], w[2];
  for (int i = 0; i < 8; ++i) {
    const __m512 a = _mm512_loadu_ps(v + 32 * i), b = _mm512_loadu_ps(v + 32 * i + 16);
    t[i] = _mm512_add_ps(_mm512_shuffle_f32x4(a, b, _MM_SHUFFLE(1, 0, 1, 0)),
                         _mm512_shuffle_f32x4(a, b, _MM_SHUFFLE(3, 2, 3, 2)));
  }
  for (int i = 0; i < 4; ++i)
    u[i] = _mm512_add_ps(_mm512_shuffle_f32x4(t[2 * i], t[2 * i + 1], _MM_SHUFFLE(2, 0, 2, 0)),
                         _mm512_shuffle_f32x4(t[2 * i], t[2 * i + 1], _MM_SHUFFLE(3, 1, 3, 1)));
  for (int i = 0; i < 2; ++i)
    w[i] = _mm512_add_ps(_mm512_unpacklo_ps(u[2 * i], u[2 * i + 1]),
                         _mm512_unpackhi_ps(u[2 * i], u[2 * i + 1]));
  const __m512 z = _mm512_add_ps(_mm512_shuffle_ps(w[0], w[1], _MM_SHUFFLE(1, 0, 1, 0)),
                                 _mm512_shuffle_ps(w[0], w[1], _MM_SHUFFLE(3, 2, 3, 2)));
  // z[4k + j] is the sum of v + 16 (4j + k)
  const __m512i perm = _mm512_setr_epi32(0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15);
  _mm512_storeu_ps(sums, _mm512_permutexvar_ps(perm, z));
#else
  for (int j = 0; j < L; ++j) {
    float s = 0.0f;
    for (int l = 0; l < L; ++l) s += v[L * j + l];
    sums[j] = s;
  }
#endif
}

// The lanes of row set in `mask`, in order, appended to dst as int16 (saturated; 16 lanes of
// room).
inline void compress_i16(uint32_t mask, const int32_t* row, int16_t* dst) {
#if defined(__AVX512F__)
  const __m512i c = _mm512_maskz_compress_epi32(static_cast<__mmask16>(mask),
                                                _mm512_loadu_si512(row));
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(dst), _mm512_cvtsepi32_epi16(c));
#else
  int n = 0;
  for (int l = 0; l < L; ++l)
    if (mask >> l & 1u) dst[n++] = static_cast<int16_t>(row[l] < INT16_MAX ? row[l] : INT16_MAX);
#endif
}

// The inverse of compress_i16: row[l] = the next of src's popcount(mask) int16 values for the lanes set in
// `mask`, `fill` elsewhere. Reads only those values.
inline void expand_i16(uint32_t mask, const int16_t* src, int32_t fill, int32_t* row) {
#if defined(__AVX512F__) && defined(__AVX512BW__) && defined(__AVX512VL__)
  const __m256i s = _mm256_maskz_loadu_epi16(static_cast<__mmask16>((1u << popcount(mask)) - 1u),
                                             src);
  _mm512_storeu_si512(row, _mm512_mask_expand_epi32(_mm512_set1_epi32(fill),
                                                    static_cast<__mmask16>(mask),
                                                    _mm512_cvtepi16_epi32(s)));
#else
  int n = 0;
  for (int l = 0; l < L; ++l) row[l] = mask >> l & 1u ? src[n++] : fill;
#endif
}

}  // namespace lanes
}  // namespace hlc_raster_cpu
