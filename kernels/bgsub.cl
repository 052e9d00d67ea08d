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
 * Layout (P = M * H * W pixels, camera-major then row-major): frames are interleaved BGR bytes;
 * the model is planar: plane 5k+0 weight, 5k+1..5k+3 mean B, G, R, 5k+4 variance of mode k, each
 * plane P values (float, or half through vload_half/vstore_half with MODEL_HALF), so that
 * neighbouring pixels are neighbouring addresses (coalesced on GPUs, vector loads on CPUs).
 *
 * Build defines: MODES (K), DETECT_SHADOWS (0/1), MODEL_HALF (0/1), H_BINS, S_BINS, V_BINS,
 * VEC (pixels per work-item: 1 for GPUs; 8 for CPUs, where each work-item works on float8 and
 * skips, with a branch, the modes that none of its 8 pixels uses and the shadow test when all 8
 * are background: PoCL's implicit vectorisation across work-items executes every select of
 * every mode instead, measured 2x slower at K = 5), TAIL (1: the last partial work-group of each
 * camera, one pixel per work-item with a bounds test; 0: whole work-groups, no test),
 * FUSED_HISTOGRAM (1: count the V histogram here with local atomics, for GPUs; VEC = 1 only).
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
#define LOAD_HALF(ptr, i) vload_half((i), (ptr))
#define STORE_HALF(ptr, i, v) vstore_half((v), (i), (ptr))
#define LOAD_UCHAR(ptr, i) ((int)(ptr)[i])
#define STORE_UCHAR(ptr, i, v) ((ptr)[i] = (uchar)(v))
#define STORE_SHORT(ptr, i, v) ((ptr)[i] = (short)(v))
#define TO_FLOAT(x) ((float)(x))
#define TABLE(t, i) ((t)[i])
#elif VEC == 8
typedef float8 floatv;
typedef int8 intv;
#define ANY(m) ((m).s0 | (m).s1 | (m).s2 | (m).s3 | (m).s4 | (m).s5 | (m).s6 | (m).s7)
#define LOAD_FLOAT(ptr, i) vload8(0, (ptr) + (i))
#define STORE_FLOAT(ptr, i, v) vstore8((v), 0, (ptr) + (i))
#define HALF_AT(ptr, i) ((__global half *)((__global ushort *)(ptr) + (i)))
#define LOAD_HALF(ptr, i) vload_half8(0, HALF_AT(ptr, i))
#define STORE_HALF(ptr, i, v) vstore_half8((v), 0, HALF_AT(ptr, i))
#define LOAD_UCHAR(ptr, i) convert_int8(vload8(0, (ptr) + (i)))
#define STORE_UCHAR(ptr, i, v) vstore8(convert_uchar8(v), 0, (ptr) + (i))
#define STORE_SHORT(ptr, i, v) vstore8(convert_short8(v), 0, (ptr) + (i))
#define TO_FLOAT(x) convert_float8(x)
#define TABLE(t, i) ((int8)((t)[(i).s0], (t)[(i).s1], (t)[(i).s2], (t)[(i).s3], \
                            (t)[(i).s4], (t)[(i).s5], (t)[(i).s6], (t)[(i).s7]))
#else
#error "VEC must be 1 or 8"
#endif

#if MODEL_HALF
#define LOAD_PLANE(plane, p) LOAD_HALF(model, (size_t)(plane) * P + (p))
#define STORE_PLANE(plane, p, v) STORE_HALF(model, (size_t)(plane) * P + (p), (v))
#else
#define LOAD_PLANE(plane, p) LOAD_FLOAT(model, (size_t)(plane) * P + (p))
#define STORE_PLANE(plane, p, v) STORE_FLOAT(model, (size_t)(plane) * P + (p), (v))
#endif

/* Swap mode i with mode i-1 where cond holds (all five parameters). */
#define SWAP_DOWN(cond, i)                                                         \
    do {                                                                           \
        const intv c_ = (cond);                                                    \
        floatv t_;                                                                 \
        t_ = w[i]; w[i] = c_ ? w[i - 1] : w[i]; w[i - 1] = c_ ? t_ : w[i - 1];     \
        t_ = mb[i]; mb[i] = c_ ? mb[i - 1] : mb[i]; mb[i - 1] = c_ ? t_ : mb[i - 1]; \
        t_ = mg[i]; mg[i] = c_ ? mg[i - 1] : mg[i]; mg[i - 1] = c_ ? t_ : mg[i - 1]; \
        t_ = mr[i]; mr[i] = c_ ? mr[i - 1] : mr[i]; mr[i - 1] = c_ ? t_ : mr[i - 1]; \
        t_ = var[i]; var[i] = c_ ? var[i - 1] : var[i]; var[i - 1] = c_ ? t_ : var[i - 1]; \
    } while (0)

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
                          const int camera_pixels,        /* H * W */
                          const int total_pixels,         /* P */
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
    const int p = cam * camera_pixels + (inside ? i : camera_pixels - 1);
    const int P = total_pixels;

#if VEC == 1
    const int bi = frames[3 * p], gi = frames[3 * p + 1], ri = frames[3 * p + 2];
#else
    const uchar16 lo = vload16(0, frames + 3 * p);
    const uchar8 hi = vload8(0, frames + 3 * p + 16);
    const intv bi = convert_int8((uchar8)(lo.s0, lo.s3, lo.s6, lo.s9, lo.sc, lo.sf, hi.s2, hi.s5));
    const intv gi = convert_int8((uchar8)(lo.s1, lo.s4, lo.s7, lo.sa, lo.sd, hi.s0, hi.s3, hi.s6));
    const intv ri = convert_int8((uchar8)(lo.s2, lo.s5, lo.s8, lo.sb, lo.se, hi.s1, hi.s4, hi.s7));
#endif
    const floatv b = TO_FLOAT(bi), g = TO_FLOAT(gi), r = TO_FLOAT(ri);
    const floatv zero = (floatv)(0.0f);

    intv n = LOAD_UCHAR(modes_used, p);
    floatv w[MODES], mb[MODES], mg[MODES], mr[MODES], var[MODES];
#pragma unroll
    for (int k = 0; k < MODES; ++k) {
        w[k] = mb[k] = mg[k] = mr[k] = var[k] = zero;
        if (ANY(k < n)) {
            w[k] = LOAD_PLANE(PLANES_PER_MODE * k + 0, p);
            mb[k] = LOAD_PLANE(PLANES_PER_MODE * k + 1, p);
            mg[k] = LOAD_PLANE(PLANES_PER_MODE * k + 2, p);
            mr[k] = LOAD_PLANE(PLANES_PER_MODE * k + 3, p);
            var[k] = LOAD_PLANE(PLANES_PER_MODE * k + 4, p);
        }
    }

    const float alpha1 = 1.0f - alpha;
    intv background = (intv)(0), fits = (intv)(0), matched = (intv)(0);
    floatv total_weight = zero;
    /* Modes are visited in order while k < n; a pruned mode shortens n at once (as OpenCV). */
#pragma unroll
    for (int k = 0; k < MODES; ++k) {
        const intv visit = k < n;
        if (ANY(visit)) {
            const intv test = visit && !fits;
            floatv weight = alpha1 * w[k] + prune;
            const floatv db = mb[k] - b, dg = mg[k] - g, dr = mr[k] - r;
            const floatv dist2 = db * db + dg * dg + dr * dr;
            background = background || (test && total_weight < background_ratio
                                        && dist2 < var_threshold * var[k]);
            const intv match = test && dist2 < var_threshold_gen * var[k];
            const floatv weight_matched = weight + alpha;
            const floatv gain = alpha / weight_matched;
            floatv var_new = var[k] + gain * (dist2 - var[k]);
            var_new = var_new > var_min ? var_new : (floatv)(var_min);
            var_new = var_new < var_max ? var_new : (floatv)(var_max);
            mb[k] = match ? mb[k] - gain * db : mb[k];
            mg[k] = match ? mg[k] - gain * dg : mg[k];
            mr[k] = match ? mr[k] - gain * dr : mr[k];
            var[k] = match ? var_new : var[k];
            weight = match ? weight_matched : weight;
            matched = match ? (intv)(k) : matched;
            fits = fits || match;
            const intv pruned = visit && weight < -prune;
            weight = pruned ? zero : weight;
            n = pruned ? n - 1 : n;
            w[k] = visit ? weight : w[k];
            total_weight = visit ? total_weight + weight : total_weight;
        }
    }
    /* The matched mode moves up past every lighter mode (ties move it too). */
    {
        intv moving = fits;
#pragma unroll
        for (int k = MODES - 1; k > 0; --k) {
            const intv here = moving && k <= matched;
            if (ANY(here)) {
                const intv swap = here && !(w[k] < w[k - 1]);
                SWAP_DOWN(swap, k);
                moving = here ? swap : moving;
            }
        }
    }
    const floatv inv_weight = (total_weight > FLT_EPSILON || total_weight < -FLT_EPSILON)
                              ? 1.0f / total_weight : zero;
#pragma unroll
    for (int k = 0; k < MODES; ++k)
        w[k] = k < n ? w[k] * inv_weight : w[k];

    /* No mode matched: a new one (replacing the lightest when all are in use), sorted in. */
    const intv add = alpha > 0.0f ? !fits : (intv)(0);
    if (ANY(add)) {
        const intv slot = n == MODES ? (intv)(MODES - 1) : n;
        const intv n_new = n == MODES ? n : n + 1;
#pragma unroll
        for (int k = 0; k < MODES; ++k) {
            const intv is_slot = add && slot == k;
            const floatv scaled = add && k < n_new - 1 ? w[k] * alpha1 : w[k];
            w[k] = is_slot ? (n_new == 1 ? (floatv)(1.0f) : (floatv)(alpha)) : scaled;
            mb[k] = is_slot ? b : mb[k];
            mg[k] = is_slot ? g : mg[k];
            mr[k] = is_slot ? r : mr[k];
            var[k] = is_slot ? (floatv)(var_init) : var[k];
        }
        intv moving = add;
#pragma unroll
        for (int k = MODES - 1; k > 0; --k) {
            const intv here = moving && k <= slot;
            if (ANY(here)) {
                const intv swap = here && !(alpha < w[k - 1]);
                SWAP_DOWN(swap, k);
                moving = here ? swap : moving;
            }
        }
        n = add ? n_new : n;
    }

    intv shadow = (intv)(0);
#if DETECT_SHADOWS
    if (ANY(!background)) {
        intv done = background;
        floatv weight_sum = zero;
#pragma unroll
        for (int k = 0; k < MODES; ++k) {
            const intv active = !done && k < n;
            if (ANY(active)) {
                const floatv num = b * mb[k] + g * mg[k] + r * mr[k];
                const floatv den = mb[k] * mb[k] + mg[k] * mg[k] + mr[k] * mr[k];
                const intv degenerate = den == 0.0f;
                const floatv a = num / (degenerate ? (floatv)(1.0f) : den);
                const floatv eb = a * mb[k] - b, eg = a * mg[k] - g, er = a * mr[k] - r;
                const floatv dist2a = eb * eb + eg * eg + er * er;
                const intv hit = active && !degenerate && num <= den && num >= shadow_tau * den
                                 && dist2a < var_threshold * var[k] * a * a;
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
#pragma unroll
        for (int k = 0; k < MODES; ++k) {
            if (ANY(k < n)) {
                STORE_PLANE(PLANES_PER_MODE * k + 0, p, w[k]);
                STORE_PLANE(PLANES_PER_MODE * k + 1, p, mb[k]);
                STORE_PLANE(PLANES_PER_MODE * k + 2, p, mg[k]);
                STORE_PLANE(PLANES_PER_MODE * k + 3, p, mr[k]);
                STORE_PLANE(PLANES_PER_MODE * k + 4, p, var[k]);
            }
        }
        STORE_UCHAR(modes_used, p, n);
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
                                 const int total_pixels,
                                 const float var_init)
{
    const int p = get_global_id(0);
    if (p >= total_pixels || !reinit[p])
        return;
    const int P = total_pixels;
#if MODEL_HALF
#define STORE_ONE(plane, v) vstore_half((v), (size_t)(plane) * P + p, model)
#else
#define STORE_ONE(plane, v) (model[(size_t)(plane) * P + p] = (v))
#endif
    STORE_ONE(0, 1.0f);
    STORE_ONE(1, (float)frames[3 * p]);
    STORE_ONE(2, (float)frames[3 * p + 1]);
    STORE_ONE(3, (float)frames[3 * p + 2]);
    STORE_ONE(4, var_init);
    for (int plane = PLANES_PER_MODE; plane < PLANES_PER_MODE * MODES; ++plane)
        STORE_ONE(plane, 0.0f);
    modes_used[p] = 1;
}
