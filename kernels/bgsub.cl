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
 *   - the camera's V-channel histogram (all pixels).
 *
 * Layout (P = M * H * W pixels, camera-major then row-major): frames are interleaved BGR bytes;
 * the model is planar: plane 5k+0 weight, 5k+1..5k+3 mean B, G, R, 5k+4 variance of mode k, each
 * plane P values (float, or half through vload_half/vstore_half with MODEL_HALF), so that
 * neighbouring work-items touch neighbouring addresses (coalesced on GPUs, vector loads on CPUs).
 * Decisions are written as selects rather than branches: PoCL vectorises across work-items.
 *
 * Build defines: MODES (K), DETECT_SHADOWS (0/1), MODEL_HALF (0/1), H_BINS, S_BINS, V_BINS,
 * TAIL (0: every work-item has a pixel, no bounds test: the launch covers whole work-groups of
 * each camera; 1: the last partial work-group of each camera, with a bounds test),
 * FUSED_HISTOGRAM (1: the V histogram is counted here with local atomics, for GPUs; 0: by
 * bgsub_v_histogram). On PoCL a bounds test around the stores, or the barrier and local counts
 * of the histogram, stop the vectorisation across work-items (measured: 16 ms -> 60-110 ms for
 * 4 x 752 x 480, K = 3), hence the split launches and the separate histogram kernel.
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
#ifndef TAIL
#define TAIL 0
#endif
#ifndef FUSED_HISTOGRAM
#define FUSED_HISTOGRAM 0
#endif

/* Plain selects: PoCL calls (does not inline) the min/max/fabs builtins, and a call in the
 * work-item loop stops its vectorisation. */
#define MAX_OF(a, b) ((a) > (b) ? (a) : (b))
#define MIN_OF(a, b) ((a) < (b) ? (a) : (b))

#define PLANES_PER_MODE 5
#define SHADOW_VALUE 127
#define FOREGROUND_VALUE 255

#if MODEL_HALF
typedef half model_t;
#define LOAD_PLANE(model, plane, p, P) vload_half((size_t)(plane) * (P) + (p), (model))
#define STORE_PLANE(model, plane, p, P, v) vstore_half((v), (size_t)(plane) * (P) + (p), (model))
#else
typedef float model_t;
#define LOAD_PLANE(model, plane, p, P) ((model)[(size_t)(plane) * (P) + (p)])
#define STORE_PLANE(model, plane, p, P, v) ((model)[(size_t)(plane) * (P) + (p)] = (v))
#endif

/* Swap mode i with mode i-1 where cond holds (all five parameters). */
#define SWAP_DOWN(cond, i)                                                    \
    do {                                                                      \
        const int c_ = (cond);                                                \
        float t_;                                                             \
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
    const int i = first_pixel + get_global_id(0);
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

    const int bi = frames[3 * p], gi = frames[3 * p + 1], ri = frames[3 * p + 2];
    const float b = (float)bi, g = (float)gi, r = (float)ri;

    float w[MODES], mb[MODES], mg[MODES], mr[MODES], var[MODES];
#pragma unroll
    for (int k = 0; k < MODES; ++k) {
        w[k] = LOAD_PLANE(model, PLANES_PER_MODE * k + 0, p, P);
        mb[k] = LOAD_PLANE(model, PLANES_PER_MODE * k + 1, p, P);
        mg[k] = LOAD_PLANE(model, PLANES_PER_MODE * k + 2, p, P);
        mr[k] = LOAD_PLANE(model, PLANES_PER_MODE * k + 3, p, P);
        var[k] = LOAD_PLANE(model, PLANES_PER_MODE * k + 4, p, P);
    }
    int n = modes_used[p];

    const float alpha1 = 1.0f - alpha;
    int background = 0, fits = 0, matched = 0;
    float total_weight = 0.0f;
    /* Modes are visited in order while k < n; a pruned mode shortens n at once (as OpenCV). */
#pragma unroll
    for (int k = 0; k < MODES; ++k) {
        const int visit = k < n;
        const int test = visit && !fits;
        float weight = alpha1 * w[k] + prune;
        const float db = mb[k] - b, dg = mg[k] - g, dr = mr[k] - r;
        const float dist2 = db * db + dg * dg + dr * dr;
        background |= test && total_weight < background_ratio && dist2 < var_threshold * var[k];
        const int match = test && dist2 < var_threshold_gen * var[k];
        const float weight_matched = weight + alpha;
        const float gain = alpha / weight_matched;
        float var_new = var[k] + gain * (dist2 - var[k]);
        var_new = var_new > var_min ? var_new : var_min;
        var_new = var_new < var_max ? var_new : var_max;
        mb[k] = match ? mb[k] - gain * db : mb[k];
        mg[k] = match ? mg[k] - gain * dg : mg[k];
        mr[k] = match ? mr[k] - gain * dr : mr[k];
        var[k] = match ? var_new : var[k];
        weight = match ? weight_matched : weight;
        matched = match ? k : matched;
        fits |= match;
        const int pruned = visit && weight < -prune;
        weight = pruned ? 0.0f : weight;
        n -= pruned;
        w[k] = visit ? weight : w[k];
        total_weight += visit ? weight : 0.0f;
    }
    /* The matched mode moves up past every lighter mode (ties move it too). */
    {
        int moving = fits;
#pragma unroll
        for (int k = MODES - 1; k > 0; --k) {
            const int here = moving && k <= matched;
            const int swap = here && !(w[k] < w[k - 1]);
            SWAP_DOWN(swap, k);
            moving = here ? swap : moving;
        }
    }
    const float inv_weight = (total_weight > FLT_EPSILON || total_weight < -FLT_EPSILON) ? 1.0f / total_weight : 0.0f;
#pragma unroll
    for (int k = 0; k < MODES; ++k)
        w[k] = k < n ? w[k] * inv_weight : w[k];

    /* No mode matched: a new one (replacing the lightest when all are in use), sorted in. */
    {
        const int add = !fits && alpha > 0.0f;
        const int slot = n == MODES ? MODES - 1 : n;
        const int n_new = n == MODES ? MODES : n + 1;
#pragma unroll
        for (int k = 0; k < MODES; ++k) {
            const int is_slot = add && k == slot;
            w[k] = is_slot ? (n_new == 1 ? 1.0f : alpha) : (add && k < n_new - 1 ? w[k] * alpha1 : w[k]);
            mb[k] = is_slot ? b : mb[k];
            mg[k] = is_slot ? g : mg[k];
            mr[k] = is_slot ? r : mr[k];
            var[k] = is_slot ? var_init : var[k];
        }
        int moving = add;
#pragma unroll
        for (int k = MODES - 1; k > 0; --k) {
            const int here = moving && k <= slot;
            const int swap = here && !(alpha < w[k - 1]);
            SWAP_DOWN(swap, k);
            moving = here ? swap : moving;
        }
        n = add ? n_new : n;
    }

    int shadow = 0;
#if DETECT_SHADOWS
    {
        int done = background;
        float weight_sum = 0.0f;
#pragma unroll
        for (int k = 0; k < MODES; ++k) {
            const int active = !done && k < n;
            const float num = b * mb[k] + g * mg[k] + r * mr[k];
            const float den = mb[k] * mb[k] + mg[k] * mg[k] + mr[k] * mr[k];
            const int zero = den == 0.0f;
            const float a = num / (zero ? 1.0f : den);
            const float eb = a * mb[k] - b, eg = a * mg[k] - g, er = a * mr[k] - r;
            const float dist2a = eb * eb + eg * eg + er * er;
            const int hit = active && !zero && num <= den && num >= shadow_tau * den
                            && dist2a < var_threshold * var[k] * a * a;
            shadow |= hit;
            weight_sum += active ? w[k] : 0.0f;
            done |= active && (zero || hit || weight_sum > background_ratio);
        }
    }
#endif
    const uchar mask_value = background ? 0 : (shadow ? SHADOW_VALUE : FOREGROUND_VALUE);

    /* HSV with OpenCV's fixed-point arithmetic (12 fractional bits). */
    const int v = MAX_OF(MAX_OF(bi, gi), ri);
    const int vmin = MIN_OF(MIN_OF(bi, gi), ri);
    const int diff = v - vmin;
    const int vr = v == ri ? -1 : 0;
    const int vg = v == gi ? -1 : 0;
    const int s = (diff * hsv_div[v] + (1 << 11)) >> 12;
    int h = (vr & (gi - bi)) + (~vr & ((vg & (bi - ri + 2 * diff)) + (~vg & (ri - gi + 4 * diff))));
    h = (h * hsv_div[256 + diff] + (1 << 11)) >> 12;
    h += h < 0 ? 180 : 0;
    const int bin = (h * H_BINS / 180) * S_BINS + s * S_BINS / 256;

#if TAIL
    if (inside)
#endif
    {
#pragma unroll
        for (int k = 0; k < MODES; ++k) {
            STORE_PLANE(model, PLANES_PER_MODE * k + 0, p, P, w[k]);
            STORE_PLANE(model, PLANES_PER_MODE * k + 1, p, P, mb[k]);
            STORE_PLANE(model, PLANES_PER_MODE * k + 2, p, P, mg[k]);
            STORE_PLANE(model, PLANES_PER_MODE * k + 3, p, P, mr[k]);
            STORE_PLANE(model, PLANES_PER_MODE * k + 4, p, P, var[k]);
        }
        modes_used[p] = (uchar)n;
        mask[p] = mask_value;
        hs_bin[p] = (short)(mask_value == FOREGROUND_VALUE ? bin : -1);
        /* cv2's BGR2GRAY for 8 bits: 15 fractional bits, rounded. */
        grey[p] = (uchar)((bi * 3735 + gi * 19235 + ri * 9798 + (1 << 14)) >> 15);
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
    STORE_PLANE(model, 0, p, P, 1.0f);
    STORE_PLANE(model, 1, p, P, (float)frames[3 * p]);
    STORE_PLANE(model, 2, p, P, (float)frames[3 * p + 1]);
    STORE_PLANE(model, 3, p, P, (float)frames[3 * p + 2]);
    STORE_PLANE(model, 4, p, P, var_init);
    for (int plane = PLANES_PER_MODE; plane < PLANES_PER_MODE * MODES; ++plane)
        STORE_PLANE(model, plane, p, P, 0.0f);
    modes_used[p] = 1;
}
