/* Pre-processing of a frame set (thesis §3.5.2, Eq. 3.1-3.3): one launch for all M cameras.
 *
 * Per pixel, from one read of its BGR bytes:
 *   - Zivkovic's adaptive Gaussian mixture (MOG2) update and the foreground mask
 *     (0 background, 127 shadow, 255 foreground), with the same decisions as OpenCV's
 *     BackgroundSubtractorMOG2 CPU path: modes are kept sorted by weight, a sample matches the
 *     first mode within Tg variances, it is background when a mode within Tb variances lies in
 *     the first modes whose weights sum to TB, weights decay by (1 - alpha) minus the complexity
 *     reduction prior alpha * c_T and modes whose weight falls below alpha * c_T are dropped;
 *   - shadow test (Prati et al.): the pixel is a darker copy (brightness ratio a in [tau, 1]) of a
 *     background mode with a small colour distortion;
 *   - 8-bit HSV exactly as cv2.cvtColor(BGR2HSV) and the H-S bin index of foreground pixels
 *     (-1 elsewhere);
 *   - the grey level exactly as cv2.cvtColor(BGR2GRAY);
 *   - the camera's V-channel histogram (FUSED_HISTOGRAM; else bgsub_v_histogram counts it).
 *
 * Frozen pixels: the pixels inside a camera's frozen boxes (the tracked targets' regions) are not
 * learned, so that a person who stands still is not absorbed into the background. Such a pixel is
 * classified against its model as it is (the update with learning rate 0: no decay, no new mode,
 * no re-sorting, no normalisation) and its model is written back unchanged. With no boxes, every
 * pixel takes the ordinary update, bit for bit. bgsub_frozen_mask paints the boxes into a byte
 * raster first, so that a pixel's test is one load whatever the number of boxes.
 *
 * Layout (P = M * H * W pixels, camera-major then row-major): frames are interleaved BGR bytes;
 * the model is planar: plane 5k+0 weight, 5k+1..5k+3 mean B, G, R, 5k+4 variance of mode k (float,
 * or half through vload_half/vstore_half with MODEL_HALF), so that neighbouring pixels are
 * neighbouring addresses (coalesced on GPUs, vector loads on CPUs). In the model and modes_used,
 * camera c starts at c * model_camera_stride (H * W rounded up to 8, so that 8-pixel work-items
 * are aligned) and a plane holds model_plane = M * model_camera_stride values.
 *
 * Build defines: MODES (K), DETECT_SHADOWS (0/1), MODEL_HALF (0/1), H_BINS, S_BINS, V_BINS,
 * VEC (pixels per work-item: 1 for GPUs; 8 for CPUs, where each work-item works on float8 and
 * skips, with a branch, the modes that none of its 8 pixels uses and the shadow test when all 8
 * are background: PoCL's implicit vectorisation across work-items executes every select of
 * every mode instead, measured about 3x slower at K = 5 with shadows), TAIL (1: the last partial
 * work-group of each camera, one pixel per work-item with a bounds test; 0: whole work-groups,
 * no test),
 * FUSED_HISTOGRAM (1: count the V histogram here with local atomics, for GPUs; VEC = 1 only),
 * CAMERA_PIXELS_ALIGNED (1 when H * W is a multiple of 8: aligned vector accesses to the frames
 * and outputs with VEC = 8; else byte by byte, since PoCL compiles vloadn/vstoren as calls).
 */
#pragma OPENCL FP_CONTRACT OFF

#ifndef MODES
#define MODES 5
#endif
#ifndef DETECT_SHADOWS
#define DETECT_SHADOWS 1
#endif
#ifndef MODEL_HALF
#define MODEL_HALF 0
#endif
#ifndef H_BINS
#define H_BINS 10
#endif
#ifndef S_BINS
#define S_BINS 10
#endif
#ifndef V_BINS
#define V_BINS 32
#endif
#ifndef VEC
#define VEC 1
#endif
#ifndef TAIL
#define TAIL 0
#endif
#ifndef FUSED_HISTOGRAM
#define FUSED_HISTOGRAM 0
#endif
#ifndef CAMERA_PIXELS_ALIGNED
#define CAMERA_PIXELS_ALIGNED 0
#endif

#if TAIL && VEC != 1
#error "the tail launch works on one pixel per work-item"
#endif
#if FUSED_HISTOGRAM && VEC != 1
#error "the fused histogram needs one pixel per work-item"
#endif

#define PLANES_PER_MODE 5
#define SHADOW_VALUE 127
#define FOREGROUND_VALUE 255

/* Plain selects: PoCL calls (does not inline) the min/max/fabs builtins. */
#define MAX_OF(a, b) ((a) > (b) ? (a) : (b))
#define MIN_OF(a, b) ((a) < (b) ? (a) : (b))

#if MODEL_HALF
typedef half model_t;
#else
typedef float model_t;
#endif

/* Scalar or vector versions of the per-pixel values. Comparisons give 1 / 0 on scalars and
 * -1 / 0 on vectors; the code only uses them through !, &&, || and ?:, which treat both alike. */
#if VEC == 1
typedef float floatv;
typedef int intv;
#define ANY(m) (m)
#define LOAD_FLOAT(ptr, i) ((ptr)[i])
#define STORE_FLOAT(ptr, i, v) ((ptr)[i] = (v))
#define LOAD_MODES(ptr, i) ((int)(ptr)[i])
#define STORE_MODES(ptr, i, v) ((ptr)[i] = (uchar)(v))
#define LOAD_HALF(ptr, i) vload_half((i), (ptr))
#define STORE_HALF(ptr, i, v) vstore_half((v), (i), (ptr))
#define STORE_UCHAR(ptr, i, v) ((ptr)[i] = (uchar)(v))
#define STORE_SHORT(ptr, i, v) ((ptr)[i] = (short)(v))
#define TO_FLOAT(x) ((float)(x))
#define TABLE(t, i) ((t)[i])
#elif VEC == 8
typedef float8 floatv;
typedef int8 intv;
#define ANY(m) ((m).s0 | (m).s1 | (m).s2 | (m).s3 | (m).s4 | (m).s5 | (m).s6 | (m).s7)
/* The model is laid out so that each work-item's 8 values are 8-aligned: plain vector accesses
 * (PoCL compiles vload8/vstore8 as calls). */
#define LOAD_FLOAT(ptr, i) (*(__global const float8 *)((ptr) + (i)))
#define STORE_FLOAT(ptr, i, v) (*(__global float8 *)((ptr) + (i)) = (v))
#define LOAD_MODES(ptr, i) convert_int8(*(__global const uchar8 *)((ptr) + (i)))
#define STORE_MODES(ptr, i, v) (*(__global uchar8 *)((ptr) + (i)) = convert_uchar8(v))
#define HALF_AT(ptr, i) ((__global half *)((__global ushort *)(ptr) + (i)))
#define LOAD_HALF(ptr, i) vload_half8(0, HALF_AT(ptr, i))
#define STORE_HALF(ptr, i, v) vstore_half8((v), 0, HALF_AT(ptr, i))
#if CAMERA_PIXELS_ALIGNED
/* H * W is a multiple of 8: each work-item's 8 pixels start 8-aligned in the dense outputs, and
 * its 24 frame bytes 8-aligned too. */
#define STORE_UCHAR(ptr, i, v) (*(__global uchar8 *)((ptr) + (i)) = convert_uchar8(v))
#define STORE_SHORT(ptr, i, v) (*(__global short8 *)((ptr) + (i)) = convert_short8(v))
#define LOAD_FRAME_BYTES(ptr, i, c0, c1, c2)                  \
    const uchar8 c0 = *(__global const uchar8 *)((ptr) + (i));      \
    const uchar8 c1 = *(__global const uchar8 *)((ptr) + (i) + 8);  \
    const uchar8 c2 = *(__global const uchar8 *)((ptr) + (i) + 16)
#else
#define STORE_UCHAR(ptr, i, v)                                                   \
    do {                                                                         \
        const uchar8 u_ = convert_uchar8(v);                                     \
        __global uchar *d_ = (ptr) + (i);                                        \
        d_[0] = u_.s0; d_[1] = u_.s1; d_[2] = u_.s2; d_[3] = u_.s3;             \
        d_[4] = u_.s4; d_[5] = u_.s5; d_[6] = u_.s6; d_[7] = u_.s7;             \
    } while (0)
#define STORE_SHORT(ptr, i, v)                                                   \
    do {                                                                         \
        const short8 u_ = convert_short8(v);                                     \
        __global short *d_ = (ptr) + (i);                                        \
        d_[0] = u_.s0; d_[1] = u_.s1; d_[2] = u_.s2; d_[3] = u_.s3;             \
        d_[4] = u_.s4; d_[5] = u_.s5; d_[6] = u_.s6; d_[7] = u_.s7;             \
    } while (0)
#define BYTES8(s_, o)                                                            \
    ((uchar8)((s_)[(o)], (s_)[(o) + 1], (s_)[(o) + 2], (s_)[(o) + 3],            \
              (s_)[(o) + 4], (s_)[(o) + 5], (s_)[(o) + 6], (s_)[(o) + 7]))
#define LOAD_FRAME_BYTES(ptr, i, c0, c1, c2)                                     \
    const uchar8 c0 = BYTES8((ptr) + (i), 0);                                    \
    const uchar8 c1 = BYTES8((ptr) + (i), 8);                                    \
    const uchar8 c2 = BYTES8((ptr) + (i), 16)
#endif
#define TO_FLOAT(x) convert_float8(x)
#define TABLE(t, i) ((int8)((t)[(i).s0], (t)[(i).s1], (t)[(i).s2], (t)[(i).s3], \
                            (t)[(i).s4], (t)[(i).s5], (t)[(i).s6], (t)[(i).s7]))
#else
#error "VEC must be 1 or 8"
#endif

#if MODEL_HALF
#define LOAD_PLANE(plane, q) LOAD_HALF(model, (size_t)(plane) * model_plane + (q))
#define STORE_PLANE(plane, q, v) STORE_HALF(model, (size_t)(plane) * model_plane + (q), (v))
#else
#define LOAD_PLANE(plane, q) LOAD_FLOAT(model, (size_t)(plane) * model_plane + (q))
#define STORE_PLANE(plane, q, v) STORE_FLOAT(model, (size_t)(plane) * model_plane + (q), (v))
#endif

/* Floating-point operations follow OpenCV's order and contraction is off, so that the masks and
 * the model match OpenCV and the numpy reference (tests/mog2_reference.py) bit for bit on CPUs. */

/* hsv_div: 256 entries round((255 << 12) / v), then 256 entries round((180 << 12) / (6 d)), both
 * 0 at index 0 (OpenCV's fixed-point HSV tables; made by mhtrack.ops.bgsub.hsv_tables). */
__kernel void bgsub_apply(__global const uchar *frames,   /* P * 3 bytes, BGR */
                          __global model_t *model,        /* 5 * MODES planes of P */
                          __global uchar *modes_used,     /* P */
                          __global uchar *mask,           /* P: 0 / 127 / 255 */
                          __global short *hs_bin,         /* P: h_bin * S_BINS + s_bin, or -1 */
                          __global uchar *grey,           /* P */
                          __global int *v_hist,           /* M * V_BINS counts, zeroed by the host */
                          __constant int *hsv_div,        /* 512 */
                          /* M + 1 offsets (camera c's boxes are c's offset .. c+1's offset - 1),
                           * then 4 ints a box: x0, y0, x1, y1 in pixels, exclusive ends; any
                           * values (boxes may reach outside the image) */
                          __global const int *frozen_boxes,
                          /* P bytes, non-zero inside a box (bgsub_frozen_mask); read only for
                           * cameras that have boxes */
                          __global const uchar *frozen_mask,
                          const int width,                /* W */
                          const int camera_pixels,        /* H * W */
                          const int model_camera_stride,  /* H * W rounded up to a multiple of 8 */
                          const int model_plane,          /* M * model_camera_stride */
                          const int first_pixel,          /* of this launch, in each camera */
                          const float alpha,              /* learning rate of this frame */
                          const float prune,              /* -alpha * c_T */
                          const float var_threshold,      /* Tb */
                          const float background_ratio,   /* TB */
                          const float var_threshold_gen,  /* Tg */
                          const float var_init,
                          const float var_min,
                          const float var_max,
                          const float shadow_tau,
                          __local int *scratch)           /* V_BINS ints (FUSED_HISTOGRAM) */
{
    const int i = first_pixel + VEC * get_global_id(0);
    const int cam = get_global_id(1);
#if TAIL
    /* Work-items past the image redo the last pixel (in-bounds reads) and store nothing; they
     * must still reach the barrier of the fused histogram. */
    const int inside = i < camera_pixels;
#else
    const int inside = 1;
#endif
    const int i_clamped = inside ? i : camera_pixels - 1;
    const int p = cam * camera_pixels + i_clamped;        /* frames and outputs */
    const int q = cam * model_camera_stride + i_clamped;  /* model and modes_used */

#if VEC == 1
    const int bi = frames[3 * p], gi = frames[3 * p + 1], ri = frames[3 * p + 2];
#else
    LOAD_FRAME_BYTES(frames, 3 * p, c0, c1, c2);
    const intv bi = convert_int8((uchar8)(c0.s0, c0.s3, c0.s6, c1.s1, c1.s4, c1.s7, c2.s2, c2.s5));
    const intv gi = convert_int8((uchar8)(c0.s1, c0.s4, c0.s7, c1.s2, c1.s5, c2.s0, c2.s3, c2.s6));
    const intv ri = convert_int8((uchar8)(c0.s2, c0.s5, c1.s0, c1.s3, c1.s6, c2.s1, c2.s4, c2.s7));
#endif
    const floatv b = TO_FLOAT(bi), g = TO_FLOAT(gi), r = TO_FLOAT(ri);
    const floatv zero = (floatv)(0.0f);

    /* Membership of the frozen boxes. The camera is the same for every work-item of a work-group
     * (local size (L, 1)), so a camera without boxes skips this in uniform control flow. */
    intv frozen = (intv)(0);
    if (frozen_boxes[cam + 1] > frozen_boxes[cam]) {
#if VEC == 1
        frozen = frozen_mask[p] != 0;
#elif CAMERA_PIXELS_ALIGNED
        frozen = convert_int8(*(__global const uchar8 *)(frozen_mask + p)) != 0;
#else
        frozen = convert_int8(BYTES8(frozen_mask + p, 0)) != 0;
#endif
    }
    const intv learn = !frozen;
    /* the learning rate, its complement and the pruning prior of each pixel: 0, 1 and 0 where frozen */
    const floatv alpha_px = frozen ? zero : (floatv)(alpha);
    const floatv alpha1 = frozen ? (floatv)(1.0f) : (floatv)(1.0f - alpha);
    const floatv prune_px = frozen ? zero : (floatv)(prune);

    /* Only the weights live in registers; means and variances are read from the model where a
     * pixel still looks for its mode, and written back only where they change: the matched (or
     * new) mode, and the modes it passes on its way up the sorted list. */
    intv n = LOAD_MODES(modes_used, q);
    floatv w[MODES];
#pragma unroll
    for (int k = 0; k < MODES; ++k) {
        w[k] = zero;
        if (ANY(k < n))
            w[k] = LOAD_PLANE(PLANES_PER_MODE * k, q);
    }

    intv background = (intv)(0), fits = (intv)(0), matched = (intv)(0);
    floatv total_weight = zero;
    /* the mean and variance of the matched mode (below: of the new mode) and its distances */
    floatv xb = zero, xg = zero, xr = zero, xvar = zero;
    floatv xdb = zero, xdg = zero, xdr = zero, xdist2 = zero;
    /* Modes are visited in order while k < n; a pruned mode shortens n at once (as OpenCV). */
#pragma unroll
    for (int k = 0; k < MODES; ++k) {
        const intv visit = k < n;
        if (ANY(visit)) {
            floatv weight = alpha1 * w[k] + prune_px;
            /* A frozen pixel learns nothing: past the first modes that hold TB of the weight, its
             * modes can no longer make it background, and a match would change nothing. */
            const intv test = visit && !fits && !(frozen && total_weight >= background_ratio);
            if (ANY(test)) {
                const floatv mbk = LOAD_PLANE(PLANES_PER_MODE * k + 1, q);
                const floatv mgk = LOAD_PLANE(PLANES_PER_MODE * k + 2, q);
                const floatv mrk = LOAD_PLANE(PLANES_PER_MODE * k + 3, q);
                const floatv vark = LOAD_PLANE(PLANES_PER_MODE * k + 4, q);
                const floatv db = mbk - b, dg = mgk - g, dr = mrk - r;
                const floatv dist2 = db * db + dg * dg + dr * dr;
                background = background || (test && total_weight < background_ratio
                                            && dist2 < var_threshold * vark);
                const intv match = test && dist2 < var_threshold_gen * vark;
                /* keep what the update of the matched mode needs; it is done once, below */
                xb = match ? mbk : xb;
                xg = match ? mgk : xg;
                xr = match ? mrk : xr;
                xvar = match ? vark : xvar;
                xdb = match ? db : xdb;
                xdg = match ? dg : xdg;
                xdr = match ? dr : xdr;
                xdist2 = match ? dist2 : xdist2;
                weight = match ? weight + alpha_px : weight;
                matched = match ? (intv)(k) : matched;
                fits = fits || match;
            }
            const intv pruned = visit && weight < -prune_px;
            weight = pruned ? zero : weight;
            n = pruned ? n - 1 : n;
            w[k] = visit ? weight : w[k];
            total_weight = visit ? total_weight + weight : total_weight;
        }
    }
    if (ANY(fits)) {
        floatv weight_matched = zero;
#pragma unroll
        for (int k = 0; k < MODES; ++k)
            weight_matched = matched == k ? w[k] : weight_matched;
        const floatv gain = alpha_px / (fits ? weight_matched : (floatv)(1.0f));
        floatv var_new = xvar + gain * (xdist2 - xvar);
        var_new = var_new > var_min ? var_new : (floatv)(var_min);
        var_new = var_new < var_max ? var_new : (floatv)(var_max);
        xb = xb - gain * xdb;
        xg = xg - gain * xdg;
        xr = xr - gain * xdr;
        xvar = var_new;
    }
    /* The matched mode moves up past every lighter mode (ties move it too), to position dst. */
    intv src = matched, dst = matched;
    {
        intv moving = fits && learn;
#pragma unroll
        for (int k = MODES - 1; k > 0; --k) {
            const intv here = moving && k <= matched;
            if (ANY(here)) {
                const intv swap = here && !(w[k] < w[k - 1]);
                const floatv t = w[k];
                w[k] = swap ? w[k - 1] : w[k];
                w[k - 1] = swap ? t : w[k - 1];
                dst = swap ? (intv)(k - 1) : dst;
                moving = here ? swap : moving;
            }
        }
    }
    floatv inv_weight = (total_weight > FLT_EPSILON || total_weight < -FLT_EPSILON)
                        ? 1.0f / total_weight : zero;
    inv_weight = frozen ? (floatv)(1.0f) : inv_weight;  /* frozen weights stay as they are */
#pragma unroll
    for (int k = 0; k < MODES; ++k)
        w[k] = k < n ? w[k] * inv_weight : w[k];

    /* No mode matched: a new one (replacing the lightest when all are in use), sorted in. */
    const intv add = alpha > 0.0f ? (learn && !fits) : (intv)(0);
    if (ANY(add)) {
        const intv slot = n == MODES ? (intv)(MODES - 1) : n;
        const intv n_new = n == MODES ? n : n + 1;
#pragma unroll
        for (int k = 0; k < MODES; ++k) {
            const intv is_slot = add && slot == k;
            const floatv scaled = add && k < n_new - 1 ? w[k] * alpha1 : w[k];
            w[k] = is_slot ? (n_new == 1 ? (floatv)(1.0f) : (floatv)(alpha)) : scaled;
        }
        intv moving = add, new_dst = slot;
#pragma unroll
        for (int k = MODES - 1; k > 0; --k) {
            const intv here = moving && k <= slot;
            if (ANY(here)) {
                const intv swap = here && !(alpha < w[k - 1]);
                const floatv t = w[k];
                w[k] = swap ? w[k - 1] : w[k];
                w[k - 1] = swap ? t : w[k - 1];
                new_dst = swap ? (intv)(k - 1) : new_dst;
                moving = here ? swap : moving;
            }
        }
        src = add ? slot : src;
        dst = add ? new_dst : dst;
        xb = add ? b : xb;
        xg = add ? g : xg;
        xr = add ? r : xr;
        xvar = add ? (floatv)(var_init) : xvar;
        n = add ? n_new : n;
    }
    const intv moved = (fits && learn) || add;

    /* Write the model: modes dst+1..src take the means and variances of dst..src-1, mode dst
     * takes the matched or new one (top down, so that each old value is read before it is
     * overwritten); then the weights of the modes in use. */
#if TAIL
    if (inside)
#endif
    {
#pragma unroll
        for (int j = MODES - 1; j >= 0; --j) {
            const intv in_range = moved && j >= dst && j <= src;
            if (ANY(in_range)) {
                floatv ob = LOAD_PLANE(PLANES_PER_MODE * j + 1, q);
                floatv og = LOAD_PLANE(PLANES_PER_MODE * j + 2, q);
                floatv orr = LOAD_PLANE(PLANES_PER_MODE * j + 3, q);
                floatv ov = LOAD_PLANE(PLANES_PER_MODE * j + 4, q);
                if (j > 0) {
                    const intv from_below = in_range && j > dst;
                    if (ANY(from_below)) {
                        const int i0 = j > 0 ? j - 1 : 0;
                        ob = from_below ? LOAD_PLANE(PLANES_PER_MODE * i0 + 1, q) : ob;
                        og = from_below ? LOAD_PLANE(PLANES_PER_MODE * i0 + 2, q) : og;
                        orr = from_below ? LOAD_PLANE(PLANES_PER_MODE * i0 + 3, q) : orr;
                        ov = from_below ? LOAD_PLANE(PLANES_PER_MODE * i0 + 4, q) : ov;
                    }
                }
                const intv is_dst = in_range && j == dst;
                STORE_PLANE(PLANES_PER_MODE * j + 1, q, is_dst ? xb : ob);
                STORE_PLANE(PLANES_PER_MODE * j + 2, q, is_dst ? xg : og);
                STORE_PLANE(PLANES_PER_MODE * j + 3, q, is_dst ? xr : orr);
                STORE_PLANE(PLANES_PER_MODE * j + 4, q, is_dst ? xvar : ov);
            }
        }
#pragma unroll
        for (int k = 0; k < MODES; ++k)
            if (ANY(k < n))
                STORE_PLANE(PLANES_PER_MODE * k, q, w[k]);
    }

    intv shadow = (intv)(0);
#if DETECT_SHADOWS
    /* On the updated model (read back: this work-item's own writes). */
    if (ANY(!background)) {
        intv done = background;
        floatv weight_sum = zero;
#pragma unroll
        for (int k = 0; k < MODES; ++k) {
            const intv active = !done && k < n;
            if (ANY(active)) {
                const floatv mbk = LOAD_PLANE(PLANES_PER_MODE * k + 1, q);
                const floatv mgk = LOAD_PLANE(PLANES_PER_MODE * k + 2, q);
                const floatv mrk = LOAD_PLANE(PLANES_PER_MODE * k + 3, q);
                const floatv vark = LOAD_PLANE(PLANES_PER_MODE * k + 4, q);
                const floatv num = b * mbk + g * mgk + r * mrk;
                const floatv den = mbk * mbk + mgk * mgk + mrk * mrk;
                const intv degenerate = den == 0.0f;
                const floatv a = num / (degenerate ? (floatv)(1.0f) : den);
                const floatv eb = a * mbk - b, eg = a * mgk - g, er = a * mrk - r;
                const floatv dist2a = eb * eb + eg * eg + er * er;
                const intv hit = active && !degenerate && num <= den && num >= shadow_tau * den
                                 && dist2a < var_threshold * vark * a * a;
                shadow = shadow || hit;
                weight_sum = active ? weight_sum + w[k] : weight_sum;
                done = done || (active && (degenerate || hit || weight_sum > background_ratio));
            }
        }
    }
#endif
    const intv mask_value = background ? (intv)(0)
                                       : (shadow ? (intv)(SHADOW_VALUE) : (intv)(FOREGROUND_VALUE));

    /* HSV with OpenCV's fixed-point arithmetic (12 fractional bits). */
    const intv v = MAX_OF(MAX_OF(bi, gi), ri);
    const intv vmin = MIN_OF(MIN_OF(bi, gi), ri);
    const intv diff = v - vmin;
    const intv vr = v == ri ? (intv)(-1) : (intv)(0);
    const intv vg = v == gi ? (intv)(-1) : (intv)(0);
    const intv s = (diff * TABLE(hsv_div, v) + (1 << 11)) >> 12;
    intv h = (vr & (gi - bi)) + (~vr & ((vg & (bi - ri + 2 * diff)) + (~vg & (ri - gi + 4 * diff))));
    h = (h * TABLE(hsv_div, 256 + diff) + (1 << 11)) >> 12;
    h = h < 0 ? h + 180 : h;
    const intv bin = (h * H_BINS / 180) * S_BINS + s * S_BINS / 256;

#if TAIL
    if (inside)
#endif
    {
        STORE_MODES(modes_used, q, n);
        STORE_UCHAR(mask, p, mask_value);
        STORE_SHORT(hs_bin, p, mask_value == FOREGROUND_VALUE ? bin : (intv)(-1));
        /* cv2's BGR2GRAY for 8 bits: 15 fractional bits, rounded. */
        STORE_UCHAR(grey, p, (bi * 3735 + gi * 19235 + ri * 9798 + (1 << 14)) >> 15);
    }

#if FUSED_HISTOGRAM
    /* V histogram of this work-group, added to the camera's counts. */
    const int lid = get_local_id(0);
    const int group = get_local_size(0);
    for (int j = lid; j < V_BINS; j += group)
        scratch[j] = 0;
    barrier(CLK_LOCAL_MEM_FENCE);
    if (inside)
        atomic_inc(&scratch[v * V_BINS / 256]);
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int j = lid; j < V_BINS; j += group) {
        const int count = scratch[j];
        if (count)
            atomic_add(&v_hist[cam * V_BINS + j], count);
    }
#endif
}

/* The frozen boxes' raster for bgsub_apply: one work-item per image row (dimension 1 the camera)
 * sets the bytes of the boxes of its camera that cross the row; the host zeroes the raster first,
 * so the cost is the boxes' area. Boxes: as bgsub_apply's frozen_boxes (any values, clipped here). */
__kernel void bgsub_frozen_mask(__global const int *frozen_boxes, __global uchar *frozen_mask,
                                const int width, const int height)
{
    const int y = get_global_id(0);
    const int cam = get_global_id(1);
    if (y >= height)
        return;
    __global uchar *row = frozen_mask + ((size_t)cam * height + y) * width;
    __global const int *box = frozen_boxes + get_global_size(1) + 1 + 4 * frozen_boxes[cam];
    for (int j = frozen_boxes[cam]; j < frozen_boxes[cam + 1]; ++j, box += 4) {
        if (y < box[1] || y >= box[3])
            continue;
        const int x1 = MIN_OF(box[2], width);
        for (int x = MAX_OF(box[0], 0); x < x1; ++x)
            row[x] = 1;
    }
}

/* The V histogram for CPUs: one work-item per image row, counting into private bins, then one
 * atomic per bin and row. The frame is read a second time (3 bytes a pixel, against the
 * model's 30-100). */
__kernel void bgsub_v_histogram(__global const uchar *frames, __global int *v_hist,
                                const int width, const int height)
{
    const int y = get_global_id(0);
    const int cam = get_global_id(1);
    if (y >= height)
        return;
    int counts[V_BINS];
    for (int j = 0; j < V_BINS; ++j)
        counts[j] = 0;
    __global const uchar *row = frames + ((size_t)cam * height + y) * width * 3;
    for (int x = 0; x < width; ++x) {
        const int v = MAX_OF(MAX_OF(row[3 * x], row[3 * x + 1]), row[3 * x + 2]);
        counts[v * V_BINS / 256] += 1;
    }
    for (int j = 0; j < V_BINS; ++j)
        if (counts[j])
            atomic_add(&v_hist[cam * V_BINS + j], counts[j]);
}

/* Re-initialise the model where reinit[p] != 0: one mode (weight 1, mean the current pixel,
 * variance var_init), the other modes cleared. Pixels where reinit[p] == 0 are not touched. */
__kernel void bgsub_reinitialise(__global const uchar *frames,
                                 __global model_t *model,
                                 __global uchar *modes_used,
                                 __global const uchar *reinit,
                                 const int camera_pixels,
                                 const int model_camera_stride,
                                 const int model_plane,
                                 const float var_init)
{
    const int i = get_global_id(0);
    const int cam = get_global_id(1);
    if (i >= camera_pixels)
        return;
    const int p = cam * camera_pixels + i;
    if (!reinit[p])
        return;
    const int q = cam * model_camera_stride + i;
#if MODEL_HALF
#define STORE_ONE(plane, v) vstore_half((v), (size_t)(plane) * model_plane + q, model)
#else
#define STORE_ONE(plane, v) (model[(size_t)(plane) * model_plane + q] = (v))
#endif
    STORE_ONE(0, 1.0f);
    STORE_ONE(1, (float)frames[3 * p]);
    STORE_ONE(2, (float)frames[3 * p + 1]);
    STORE_ONE(3, (float)frames[3 * p + 2]);
    STORE_ONE(4, var_init);
    for (int plane = PLANES_PER_MODE; plane < PLANES_PER_MODE * MODES; ++plane)
        STORE_ONE(plane, 0.0f);
    modes_used[q] = 1;
}
