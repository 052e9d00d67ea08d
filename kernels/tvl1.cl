// TV-L1 optical flow (Zach, Pock, Bischof 2007; the scheme of Sanchez, Meinhardt-Llopis, Facciolo,
// IPOL 2013, with OpenCV DualTVL1's pyramid, warping and stopping rule).
//
// Every kernel runs all M cameras of a frame set: global id 2 is the camera (or plane). Level
// arrays are planar float32, [camera][plane][rows][pitch]: each plane is the W x H image inside a
// zero halo (HALO rows above and below, HALO columns left, and at least HALO right: pitch = W
// rounded up to VEC, + 2 HALO), so that neighbour reads are plain contiguous vector loads that stay
// in bounds (clamped indices would be gathers). Kernels write only the inside, so the halo stays
// zero.
// Flow u is in pixels of its level. u (2 planes) and the dual variable p (4 planes: p11 p12 p21 p22)
// are double-buffered, because the fused iteration reads neighbours of both; which copy is current
// lives on the device in `state` (int4 per camera: current u copy, current p copy, converged flag,
// iteration count), so a camera that has converged skips the rest of its warp without a host round
// trip.

#define HALO 2

// PoCL does not inline its min/max/clamp/floor/fabs builtins, which stops it vectorising across
// work-items: plain comparisons instead.
#define MIN(a, b) ((a) < (b) ? (a) : (b))
#define MAX(a, b) ((a) > (b) ? (a) : (b))
#define CLAMP(v, lo, hi) MIN(MAX((v), (lo)), (hi))
// A helper left as a call stops the vectoriser too.
#define INLINE __attribute__((always_inline)) inline

// The per-pixel kernels are written for VEC pixels of a row per work-item (explicit SIMD: PoCL
// does not vectorise them across work-items by itself). Rows are padded to a multiple of VEC.
#define VEC 8
#define floatV float8
#define intV int8
#define VLOAD vload8
#define VSTORE vstore8
#define LANES ((int8)(0, 1, 2, 3, 4, 5, 6, 7))
#define HSUM(v) ((v).s0 + (v).s1 + (v).s2 + (v).s3 + (v).s4 + (v).s5 + (v).s6 + (v).s7)

// Stores the first `count` lanes (all of them when count >= VEC): pixels past the row's end stay
// untouched.
INLINE void tvl1_store(__global float *dst, floatV v, int count)
{
    if (count >= VEC) {
        VSTORE(v, 0, dst);
    } else {
        float lanes[VEC];
        VSTORE(v, 0, lanes);
        for (int j = 0; j < count; ++j)
            dst[j] = lanes[j];
    }
}

#define STATE_U 0
#define STATE_P 1
#define STATE_DONE 2
#define STATE_ITERS 3

#define CONTROL_RESET_LEVEL 0
#define CONTROL_BEGIN_WARP 1
#define CONTROL_AFTER_ITERATE 2
#define CONTROL_AFTER_MEDIAN 3

// Size of one padded plane, and the offset of pixel (0, 0) in it.
INLINE size_t tvl1_plane(int h, int pitch) { return (size_t)pitch * (h + 2 * HALO); }
INLINE int tvl1_origin(int pitch) { return HALO * pitch + HALO; }

// Bilinear resampling with OpenCV's INTER_LINEAR mapping: source = (dst + 0.5) * scale - 0.5,
// clamped to the image. `gain` scales the values (grey conversion, flow units). Sources are
// described by pitch, plane stride and origin (raw input: W, W*H, 0); destinations are padded
// level planes. Global id 2 runs over the planes.
#ifndef SRC_T
#define SRC_T float
#endif
__kernel void tvl1_resize(__global const SRC_T *src, int src_w, int src_h, int src_pitch, int src_plane,
                          int src_origin, __global float *dst, int dst_w, int dst_h, int dst_pitch,
                          float scale_x, float scale_y, float gain)
{
    const int x = get_global_id(0), y = get_global_id(1), plane = get_global_id(2);
    if (x >= dst_w || y >= dst_h)
        return;
    const float sx = CLAMP((x + 0.5f) * scale_x - 0.5f, 0.0f, (float)(src_w - 1));
    const float sy = CLAMP((y + 0.5f) * scale_y - 0.5f, 0.0f, (float)(src_h - 1));
    const int x0 = (int)sx, y0 = (int)sy;  // sx, sy >= 0: truncation is floor
    const int x1 = MIN(x0 + 1, src_w - 1), y1 = MIN(y0 + 1, src_h - 1);
    const float fx = sx - x0, fy = sy - y0;
    __global const SRC_T *s = src + (size_t)plane * src_plane + src_origin;
    const float top = (float)s[y0 * src_pitch + x0] * (1.0f - fx) + (float)s[y0 * src_pitch + x1] * fx;
    const float bottom = (float)s[y1 * src_pitch + x0] * (1.0f - fx) + (float)s[y1 * src_pitch + x1] * fx;
    dst[plane * tvl1_plane(dst_h, dst_pitch) + tvl1_origin(dst_pitch) + y * dst_pitch + x] =
        gain * (top * (1.0f - fy) + bottom * fy);
}

// Centred differences of every image plane, the border pixel repeated (OpenCV's centeredGradient),
// written with the image as what the warp samples: taps[camera][y][x] = (I, dI/dx, dI/dy, 0),
// without halo, so that each bicubic tap is one float4 load. Each work-item does VEC pixels.
__kernel void tvl1_gradient(__global const float *img, __global float4 *taps, int w, int h, int pitch)
{
    const int x = get_global_id(0) * VEC, y = get_global_id(1), cam = get_global_id(2);
    if (x >= w || y >= h)
        return;
    const size_t n = tvl1_plane(h, pitch);
    const int i = y * pitch + x;
    __global const float *im = img + n * cam + tvl1_origin(pitch);
    const intV xs = x + LANES;
    const floatV c = VLOAD(0, im + i);
    const floatV l = xs > 0 ? VLOAD(0, im + i - 1) : c;
    const floatV r = xs < w - 1 ? VLOAD(0, im + i + 1) : c;
    const floatV u = y > 0 ? VLOAD(0, im + i - pitch) : c;
    const floatV d = y < h - 1 ? VLOAD(0, im + i + pitch) : c;
    float vi[VEC], vx[VEC], vy[VEC];
    VSTORE(c, 0, vi);
    VSTORE(0.5f * (r - l), 0, vx);
    VSTORE(0.5f * (d - u), 0, vy);
    __global float4 *t = taps + ((size_t)cam * h + y) * w + x;
    const int count = MIN(VEC, w - x);
    for (int j = 0; j < count; ++j)
        t[j] = (float4)(vi[j], vx[j], vy[j], 0.0f);
}

// Cubic weights with A = -0.75 (OpenCV's INTER_CUBIC) for the taps -1, 0, 1, 2.
INLINE float4 tvl1_cubic_weights(float f)
{
    const float a = -0.75f;
    const float4 t = (float4)(1.0f + f, f, 1.0f - f, 2.0f - f);
    const float4 near_w = ((a + 2.0f) * t - (a + 3.0f)) * t * t + 1.0f;
    const float4 far_w = ((a * t - 5.0f * a) * t + 8.0f * a) * t - 4.0f * a;
    return (float4)(far_w.x, near_w.y, near_w.z, far_w.w);
}

// One warp: I1, dI1/dx and dI1/dy (the taps of tvl1_gradient) sampled bicubically at x + u, taps
// outside the image being 0, then the constant part of the linearised data term,
// rho_c = I1(x+u0) - grad I1(x+u0) . u0 - I0.
// data holds [camera][3]: I1wx, I1wy, rho_c.
__kernel void tvl1_warp(__global const float *i0, __global const float4 *taps,
                        __global const float *u_a, __global const float *u_b,
                        __global const int *state, __global float *data, int w, int h, int pitch)
{
    const int x = get_global_id(0), y = get_global_id(1), cam = get_global_id(2);
    if (x >= w || y >= h)
        return;
    const size_t n = tvl1_plane(h, pitch);
    const int o = tvl1_origin(pitch), i = y * pitch + x;
    __global const float *u = (state[4 * cam + STATE_U] ? u_b : u_a) + 2 * n * cam + o;
    const float u1 = u[i], u2 = u[n + i];
    // Clamping first keeps a runaway (or NaN) flow from producing an out-of-range index.
    const float px = MIN(MAX(x + u1, -2.0f), w + 1.0f);
    const float py = MIN(MAX(y + u2, -2.0f), h + 1.0f);
    // px, py >= -2: truncation after the shift is floor (the floor builtin is a call on PoCL).
    const int x0 = (int)(px + 2.0f) - 2, y0 = (int)(py + 2.0f) - 2;
    const float4 wx = tvl1_cubic_weights(px - x0), wy = tvl1_cubic_weights(py - y0);
    __global const float4 *t = taps + (size_t)cam * w * h;
    const int c0 = CLAMP(x0 - 1, 0, w - 1), c1 = CLAMP(x0, 0, w - 1);
    const int c2 = CLAMP(x0 + 1, 0, w - 1), c3 = CLAMP(x0 + 2, 0, w - 1);
    const float wys[4] = {wy.x, wy.y, wy.z, wy.w};
    float4 s = (float4)(0.0f);
    // Taps outside the image count as 0 (OpenCV's remap with BORDER_CONSTANT); the clamped index
    // only keeps the load in bounds.
    const float4 inside_x = (float4)(x0 >= 1 && x0 <= w, x0 >= 0 && x0 < w, x0 >= -1 && x0 < w - 1,
                                     x0 >= -2 && x0 < w - 2);
    const float4 wxi = wx * inside_x;
    for (int j = 0; j < 4; ++j) {
        const int r = y0 + j - 1;
        __global const float4 *row = t + CLAMP(r, 0, h - 1) * w;
        const float wr = r >= 0 && r < h ? wys[j] : 0.0f;
        s += wr * (wxi.x * row[c0] + wxi.y * row[c1] + wxi.z * row[c2] + wxi.w * row[c3]);
    }
    // s = (I1, dI1/dx, dI1/dy, 0) at x + u
    __global float *d = data + 3 * n * cam + o;
    d[i] = s.y;
    d[n + i] = s.z;
    d[2 * n + i] = s.x - s.y * u1 - s.z * u2 - i0[n * cam + o + i];
}

// u_new at pixels i..i+VEC-1 of row y (columns xs): the thresholding step v = TH(u), then
// u = v + theta div p. The backward differences read the halo at the first column and row, and the
// masks zero them there.
INLINE void tvl1_primal(__global const float *u, __global const float *d, __global const float *p,
                        size_t n, int i, int pitch, intV xs, int y, float lt, float theta,
                        floatV *n1, floatV *n2)
{
    const floatV u1 = VLOAD(0, u + i), u2 = VLOAD(0, u + n + i);
    const floatV ix = VLOAD(0, d + i), iy = VLOAD(0, d + n + i), rc = VLOAD(0, d + 2 * n + i);
    const floatV rho = rc + ix * u1 + iy * u2;
    const floatV g = ix * ix + iy * iy;
    const floatV thr = lt * g;
    const floatV zero = (floatV)(0.0f), plus = (floatV)(lt), minus = (floatV)(-lt);
    const floatV k_small = rho < -thr ? plus : (rho > thr ? minus : zero);
    const floatV q = -rho / (g > FLT_EPSILON ? g : (floatV)(FLT_EPSILON));
    const floatV k_big = q < minus ? minus : (q > plus ? plus : q);
    const floatV k = g > FLT_EPSILON ? k_big : k_small;
    const floatV left = xs > 0 ? (floatV)(1.0f) : zero;
    const float up = y > 0 ? 1.0f : 0.0f;
    const floatV div1 = VLOAD(0, p + i) - left * VLOAD(0, p + i - 1)
                      + VLOAD(0, p + n + i) - up * VLOAD(0, p + n + i - pitch);
    const floatV div2 = VLOAD(0, p + 2 * n + i) - left * VLOAD(0, p + 2 * n + i - 1)
                      + VLOAD(0, p + 3 * n + i) - up * VLOAD(0, p + 3 * n + i - pitch);
    *n1 = u1 + k * ix + theta * div1;
    *n2 = u2 + k * iy + theta * div2;
}

// u_new of VEC pixels (columns x.., row y) into a local tile row, or zeros outside the image.
INLINE void tvl1_primal_to_tile(__global const float *u, __global const float *d, __global const float *p,
                                size_t n, int pitch, int w, int h, int x, int y, float lt, float theta,
                                __local float *t1, __local float *t2)
{
    floatV n1 = (floatV)(0.0f), n2 = (floatV)(0.0f);
    if (x < w && y < h)
        tvl1_primal(u, d, p, n, y * pitch + x, pitch, x + LANES, y, lt, theta, &n1, &n2);
    VSTORE(n1, 0, t1);
    VSTORE(n2, 0, t2);
}

// One fused primal-dual iteration: u_new from (u, p), then p_new from the forward gradient of u_new.
// Each work-group first puts u_new of its tile, plus one column block to the right and one row
// below, into local memory (so one launch does both updates, and each u_new is computed about
// once), then updates p from it; at the last column (row) the forward difference is zeroed.
// Reads the current copies, writes the other ones; each work-group leaves the sum of
// |u_new - u|^2 over its pixels in `partial` for tvl1_control.
// tile: 2 x (LY + 1) x (LX + 1) VEC floats; scratch: LX x LY floats.
__kernel void tvl1_iterate(__global float *u_a, __global float *u_b,
                           __global float *p_a, __global float *p_b,
                           __global const float *data, __global const int *state,
                           __global float *partial, __local float *tile, __local float *scratch,
                           int w, int h, int pitch, float lt, float theta, float taut)
{
    const int cam = get_global_id(2);
    // Uniform over the work-group (one camera per group), so returning before the barriers is safe.
    if (state[4 * cam + STATE_DONE])
        return;
    const int x = get_global_id(0) * VEC, y = get_global_id(1);
    const int lx = get_local_id(0), ly = get_local_id(1);
    const int nx = get_local_size(0), ny = get_local_size(1);
    const size_t n = tvl1_plane(h, pitch);
    const int o = tvl1_origin(pitch);
    const int cu = state[4 * cam + STATE_U], cp = state[4 * cam + STATE_P];
    __global const float *u_in = (cu ? u_b : u_a) + 2 * n * cam + o;
    __global float *u_out = (cu ? u_a : u_b) + 2 * n * cam + o;
    __global const float *p_in = (cp ? p_b : p_a) + 4 * n * cam + o;
    __global float *p_out = (cp ? p_a : p_b) + 4 * n * cam + o;
    __global const float *d = data + 3 * n * cam + o;

    const int stride = (nx + 1) * VEC;
    __local float *t1 = tile, *t2 = tile + (ny + 1) * stride;
    const int at = ly * stride + lx * VEC;
    tvl1_primal_to_tile(u_in, d, p_in, n, pitch, w, h, x, y, lt, theta, t1 + at, t2 + at);
    if (lx == nx - 1)
        tvl1_primal_to_tile(u_in, d, p_in, n, pitch, w, h, x + VEC, y, lt, theta, t1 + at + VEC, t2 + at + VEC);
    if (ly == ny - 1) {
        tvl1_primal_to_tile(u_in, d, p_in, n, pitch, w, h, x, y + 1, lt, theta, t1 + at + stride,
                            t2 + at + stride);
        if (lx == nx - 1)
            tvl1_primal_to_tile(u_in, d, p_in, n, pitch, w, h, x + VEC, y + 1, lt, theta,
                                t1 + at + stride + VEC, t2 + at + stride + VEC);
    }
    barrier(CLK_LOCAL_MEM_FENCE);

    float err = 0.0f;
    if (x < w && y < h) {
        const int i = y * pitch + x;
        const intV xs = x + LANES;
        const floatV c1 = VLOAD(0, t1 + at), c2 = VLOAD(0, t2 + at);
        const floatV r1 = VLOAD(0, t1 + at + 1), r2 = VLOAD(0, t2 + at + 1);
        const floatV b1 = VLOAD(0, t1 + at + stride), b2 = VLOAD(0, t2 + at + stride);
        const floatV zero = (floatV)(0.0f);
        const floatV mx = xs < w - 1 ? (floatV)(1.0f) : zero;
        const float my = y < h - 1 ? 1.0f : 0.0f;
        const floatV g1x = (r1 - c1) * mx, g1y = (b1 - c1) * my;
        const floatV g2x = (r2 - c2) * mx, g2y = (b2 - c2) * my;
        const floatV s1 = 1.0f / (1.0f + taut * sqrt(g1x * g1x + g1y * g1y));
        const floatV s2 = 1.0f / (1.0f + taut * sqrt(g2x * g2x + g2y * g2y));
        const int count = w - x;
        tvl1_store(p_out + i, (VLOAD(0, p_in + i) + taut * g1x) * s1, count);
        tvl1_store(p_out + n + i, (VLOAD(0, p_in + n + i) + taut * g1y) * s1, count);
        tvl1_store(p_out + 2 * n + i, (VLOAD(0, p_in + 2 * n + i) + taut * g2x) * s2, count);
        tvl1_store(p_out + 3 * n + i, (VLOAD(0, p_in + 3 * n + i) + taut * g2y) * s2, count);
        const floatV e1 = c1 - VLOAD(0, u_in + i), e2 = c2 - VLOAD(0, u_in + n + i);
        tvl1_store(u_out + i, c1, count);
        tvl1_store(u_out + n + i, c2, count);
        const floatV e = xs < w ? e1 * e1 + e2 * e2 : zero;
        err = HSUM(e);
    }
    const int lid = ly * nx + lx;
    scratch[lid] = err;
    barrier(CLK_LOCAL_MEM_FENCE);
    if (lid == 0) {
        float s = 0.0f;
        for (int j = 0; j < nx * ny; ++j)
            s += scratch[j];
        const int groups_x = get_num_groups(0);
        partial[(size_t)cam * groups_x * get_num_groups(1) + get_group_id(1) * groups_x + get_group_id(0)] = s;
    }
}

// Median filter (size MEDIAN: 3 or 5) of both flow planes, border pixels repeated: the current u copy
// into the other one, as fixed compare-exchange networks (registers only, VEC pixels at a time).
// 3x3: forgetful selection (keep n/2 + 2 values, push the smallest and the largest to the ends
// and forget them, take in the next value, repeat; the one left is the median). 5x5: sort the
// window's columns, then its rows; the median is then the median of 13 candidates, found by
// forgetful selection. (Both networks were checked exhaustively against sorting.)
#ifndef MEDIAN
#define MEDIAN 5
#endif
#define CS(a, b) { const floatV lo_ = MIN(a, b); b = MAX(a, b); a = lo_; }
// Column c of a row, the edge pixel repeated outside: all three loads are made (the halo keeps the
// plain one in bounds), so that the choice is a select rather than a branch.
INLINE floatV tvl1_tap(__global const float *q, intV cs, int c, int w)
{
    const floatV inside = VLOAD(0, q + c), first = (floatV)(q[0]), last = (floatV)(q[w - 1]);
    return cs < 0 ? first : (cs >= w ? last : inside);
}
#define TAP(q, k) tvl1_tap(q, xs + (k), x + (k), w)

// Columns x - 2 .. x + 13 of a row, edge repeated, for the 5x5 network: the columns of all
// VEC windows are sorted at once. Past the row's end the loads run into the halo or the next row:
// in bounds, and replaced.
#define floatW float16
#define CSW(a, b) { const floatW lo_ = MIN(a, b); b = MAX(a, b); a = lo_; }
// A macro, not a function: float16 arguments and results break the calling convention on AVX2
// without AVX-512 (for vload16 too), so the row is put together from two VEC loads.
#define TAPW(dst, q)                                                                              \
    floatW dst;                                                                                   \
    {                                                                                             \
        const int16 cs_ = x - 2 + (int16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);   \
        const floatW in_ = (floatW)(VLOAD(0, (q) + x - 2), VLOAD(0, (q) + x + 6));                \
        dst = cs_ < 0 ? (floatW)((q)[0]) : (cs_ >= w ? (floatW)((q)[w - 1]) : in_);              \
    }

INLINE floatV tvl1_median_at(__global const float *u, int x, int y, int w, int h, int pitch)
{
    const intV xs = x + LANES;
#if MEDIAN == 5
    __global const float *q0 = u + CLAMP(y + -2, 0, h - 1) * pitch;
    __global const float *q1 = u + CLAMP(y + -1, 0, h - 1) * pitch;
    __global const float *q2 = u + CLAMP(y + 0, 0, h - 1) * pitch;
    __global const float *q3 = u + CLAMP(y + 1, 0, h - 1) * pitch;
    __global const float *q4 = u + CLAMP(y + 2, 0, h - 1) * pitch;
    // Columns: the five rows, 2 VEC wide from x - 2, sorted down each column (edge repeated).
    TAPW(s0, q0) TAPW(s1, q1) TAPW(s2, q2) TAPW(s3, q3) TAPW(s4, q4)
    CSW(s0, s1) CSW(s3, s4) CSW(s2, s4) CSW(s2, s3) CSW(s0, s3) CSW(s0, s2) CSW(s1, s4) CSW(s1, s3) CSW(s1, s2)
    // The window's column k, rank r, for all VEC pixels; then each rank sorted across k.
    floatV m00 = s0.s01234567, m01 = s0.s12345678, m02 = s0.s23456789, m03 = s0.s3456789a, m04 = s0.s456789ab;
    floatV m10 = s1.s01234567, m11 = s1.s12345678, m12 = s1.s23456789, m13 = s1.s3456789a, m14 = s1.s456789ab;
    floatV m20 = s2.s01234567, m21 = s2.s12345678, m22 = s2.s23456789, m23 = s2.s3456789a, m24 = s2.s456789ab;
    floatV m30 = s3.s01234567, m31 = s3.s12345678, m32 = s3.s23456789, m33 = s3.s3456789a, m34 = s3.s456789ab;
    floatV m40 = s4.s01234567, m41 = s4.s12345678, m42 = s4.s23456789, m43 = s4.s3456789a, m44 = s4.s456789ab;
    CS(m00, m01) CS(m03, m04) CS(m02, m04) CS(m02, m03) CS(m00, m03) CS(m00, m02) CS(m01, m04) CS(m01, m03) CS(m01, m02)
    CS(m10, m11) CS(m13, m14) CS(m12, m14) CS(m12, m13) CS(m10, m13) CS(m10, m12) CS(m11, m14) CS(m11, m13) CS(m11, m12)
    CS(m20, m21) CS(m23, m24) CS(m22, m24) CS(m22, m23) CS(m20, m23) CS(m20, m22) CS(m21, m24) CS(m21, m23) CS(m21, m22)
    CS(m30, m31) CS(m33, m34) CS(m32, m34) CS(m32, m33) CS(m30, m33) CS(m30, m32) CS(m31, m34) CS(m31, m33) CS(m31, m32)
    CS(m40, m41) CS(m43, m44) CS(m42, m44) CS(m42, m43) CS(m40, m43) CS(m40, m42) CS(m41, m44) CS(m41, m43) CS(m41, m42)
    // Rows and columns sorted: the median is the median of these 13 (the others have at least
    // 13 values on one side).
    CS(m03, m04) CS(m04, m12) CS(m12, m13) CS(m13, m14) CS(m14, m21) CS(m21, m22)
    CS(m22, m23) CS(m21, m22) CS(m14, m21) CS(m13, m14) CS(m12, m13) CS(m04, m12)
    CS(m03, m04) CS(m04, m12) CS(m12, m13) CS(m13, m14) CS(m14, m21) CS(m21, m22)
    CS(m22, m30) CS(m21, m22) CS(m14, m21) CS(m13, m14) CS(m12, m13) CS(m04, m12)
    CS(m12, m13) CS(m13, m14) CS(m14, m21) CS(m21, m22) CS(m22, m31) CS(m21, m22)
    CS(m14, m21) CS(m13, m14) CS(m12, m13) CS(m13, m14) CS(m14, m21) CS(m21, m22)
    CS(m22, m32) CS(m21, m22) CS(m14, m21) CS(m13, m14) CS(m14, m21) CS(m21, m22)
    CS(m22, m40) CS(m21, m22) CS(m14, m21) CS(m21, m22) CS(m22, m41) CS(m21, m22)
    return m22;
#else
    __global const float *q0 = u + CLAMP(y + -1, 0, h - 1) * pitch;
    __global const float *q1 = u + CLAMP(y + 0, 0, h - 1) * pitch;
    __global const float *q2 = u + CLAMP(y + 1, 0, h - 1) * pitch;
    floatV v0 = TAP(q0, -1), v1 = TAP(q0, 0), v2 = TAP(q0, 1);
    floatV v3 = TAP(q1, -1), v4 = TAP(q1, 0), v5 = TAP(q1, 1);
    floatV v6 = TAP(q2, -1), v7 = TAP(q2, 0), v8 = TAP(q2, 1);
    CS(v0, v1) CS(v1, v2) CS(v2, v3) CS(v3, v4) CS(v4, v5) CS(v3, v4)
    CS(v2, v3) CS(v1, v2) CS(v0, v1) CS(v1, v2) CS(v2, v3) CS(v3, v4)
    CS(v4, v6) CS(v3, v4) CS(v2, v3) CS(v1, v2) CS(v2, v3) CS(v3, v4)
    CS(v4, v7) CS(v3, v4) CS(v2, v3) CS(v3, v4) CS(v4, v8) CS(v3, v4)
    return v4;
#endif
}

__kernel void tvl1_median(__global float *u_a, __global float *u_b, __global const int *state,
                          int w, int h, int pitch)
{
    const int x = get_global_id(0) * VEC, y = get_global_id(1), cam = get_global_id(2);
    if (state[4 * cam + STATE_DONE] || x >= w || y >= h)
        return;
    const size_t n = tvl1_plane(h, pitch);
    const int o = tvl1_origin(pitch), i = y * pitch + x;
    const int cu = state[4 * cam + STATE_U];
    __global const float *u_in = (cu ? u_b : u_a) + 2 * n * cam + o;
    __global float *u_out = (cu ? u_a : u_b) + 2 * n * cam + o;
    tvl1_store(u_out + i, tvl1_median_at(u_in, x, y, w, h, pitch), w - x);
    tvl1_store(u_out + n + i, tvl1_median_at(u_in + n, x, y, w, h, pitch), w - x);
}

// Book-keeping between launches, one work-group per camera (global (L, M), local (L, 1)):
// RESET_LEVEL: current copies = a, not converged; BEGIN_WARP: not converged;
// AFTER_ITERATE: swap the current copies, count the iteration, and mark the camera converged when
// the summed squared update (the iterate kernel's `partial`) is at most `stop`;
// AFTER_MEDIAN: swap the current u copy.
__kernel void tvl1_control(__global int *state, __global const float *partial, int n_partial,
                           int mode, float stop, __local float *scratch)
{
    const int cam = get_global_id(1), lid = get_local_id(0), lsize = get_local_size(0);
    __global int *st = state + 4 * cam;
    const int done = st[STATE_DONE];
    float s = 0.0f;
    if (mode == CONTROL_AFTER_ITERATE && !done)
        for (int j = lid; j < n_partial; j += lsize)
            s += partial[(size_t)cam * n_partial + j];
    scratch[lid] = s;
    barrier(CLK_LOCAL_MEM_FENCE);
    if (lid != 0)
        return;
    if (mode == CONTROL_RESET_LEVEL) {
        st[STATE_U] = 0;
        st[STATE_P] = 0;
        st[STATE_DONE] = 0;
    } else if (mode == CONTROL_BEGIN_WARP) {
        st[STATE_DONE] = 0;
    } else if (mode == CONTROL_AFTER_ITERATE && !done) {
        float total = 0.0f;
        for (int j = 0; j < lsize; ++j)
            total += scratch[j];
        st[STATE_U] ^= 1;
        st[STATE_P] ^= 1;
        st[STATE_ITERS] += 1;
        st[STATE_DONE] = total <= stop ? 1 : 0;
    } else if (mode == CONTROL_AFTER_MEDIAN && !done) {
        st[STATE_U] ^= 1;
    }
}

// The flow of the next finer level: the current u of the coarse level resampled bilinearly
// (OpenCV's mapping) and multiplied by `gain` (1 / scale step), into copy a of the fine level.
__kernel void tvl1_upsample(__global const float *cu_a, __global const float *cu_b, __global const int *state,
                            int src_w, int src_h, int src_pitch, __global float *dst, int dst_w, int dst_h,
                            int dst_pitch, float gain)
{
    const int x = get_global_id(0), y = get_global_id(1), cam = get_global_id(2);
    if (x >= dst_w || y >= dst_h)
        return;
    const size_t sn = tvl1_plane(src_h, src_pitch), dn = tvl1_plane(dst_h, dst_pitch);
    __global const float *u = (state[4 * cam + STATE_U] ? cu_b : cu_a) + 2 * sn * cam + tvl1_origin(src_pitch);
    const float sx = CLAMP((x + 0.5f) * ((float)src_w / dst_w) - 0.5f, 0.0f, (float)(src_w - 1));
    const float sy = CLAMP((y + 0.5f) * ((float)src_h / dst_h) - 0.5f, 0.0f, (float)(src_h - 1));
    const int x0 = (int)sx, y0 = (int)sy;
    const int x1 = MIN(x0 + 1, src_w - 1), y1 = MIN(y0 + 1, src_h - 1);
    const float fx = sx - x0, fy = sy - y0;
    __global float *out = dst + 2 * dn * cam + tvl1_origin(dst_pitch) + y * dst_pitch + x;
    for (int c = 0; c < 2; ++c) {
        __global const float *s = u + c * sn;
        const float top = s[y0 * src_pitch + x0] * (1.0f - fx) + s[y0 * src_pitch + x1] * fx;
        const float bottom = s[y1 * src_pitch + x0] * (1.0f - fx) + s[y1 * src_pitch + x1] * fx;
        out[c * dn] = gain * (top * (1.0f - fy) + bottom * fy);
    }
}

// The finished flow, interleaved and without the halo: out[camera][y][x] = (u1, u2), pixels.
__kernel void tvl1_output(__global const float *u_a, __global const float *u_b, __global const int *state,
                          __global float *out, int w, int h, int pitch)
{
    const int x = get_global_id(0), y = get_global_id(1), cam = get_global_id(2);
    if (x >= w || y >= h)
        return;
    const size_t n = tvl1_plane(h, pitch);
    __global const float *u = (state[4 * cam + STATE_U] ? u_b : u_a) + 2 * n * cam + tvl1_origin(pitch);
    const int i = y * pitch + x;
    const size_t j = ((size_t)cam * h + y) * w + x;
    out[2 * j] = u[i];
    out[2 * j + 1] = u[n + i];
}
