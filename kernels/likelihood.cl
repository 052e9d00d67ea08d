/* Colour and flow distances of every hypothesis region in every camera (thesis §3.5.5, Eq. 3.10-3.11).
 *
 * Hypotheses of one target overlap heavily, so instead of visiting every pixel of every region, each
 * (target, camera) window (the bounding rectangle of its hypotheses' regions) gets an integral
 * histogram, and a region's histogram is 4 lookups per bin. The window may be split into row bands
 * ("tiles") so that the integrals fit a bounded workspace; a region's counts are then accumulated
 * over several launches (first / last flags).
 *
 * Integral layout of a tile of gw x gh grid cells: (gh + 1) x (gw + 1) cells of `channels` values,
 * row 0 and column 0 zero, cell (y, x) = sums over the grid cells [0, x) x [0, y) of the tile.
 *   colour: only the K bins where the window's reference histogram is non-zero get a channel (the
 *           other bins enter the distance only through their sum, below): channel j < K counts the
 *           foreground pixels of bin channel_bins[j], channel K counts all foreground pixels;
 *           channels = K + 1 rounded up to CHUNK (real appearance models use ~40 of 100 bins);
 *   flow:   channel k < NBF sums the magnitudes of flow vectors in direction bin k, channel NBF counts
 *           the vectors; channels = FLOW_CHANNELS. Padding channels are zero.
 * Both integrals are integers, so that a region's sums are exact: float prefix sums lose ~1e-7 of
 * the tile's total in the subtraction, and the square roots of Eq. 3.10-3.11 turn such an error in a
 * bin that should be empty into ~1e-3 of distance. Flow magnitudes are fixed point (1/65536 pixel,
 * clamped at 1e6 pixels) in 64-bit sums.
 * Colour counts are stored as COLOUR_T: uint, or ushort when the host knows that every region of the
 * launch has fewer than 65536 grid cells: the prefix sums then wrap modulo 65536, but a region's
 * count (< 65536) is still exact modulo 65536, and the integral moves half the bytes.
 * Colour grid: pixel (gx * stride, gy * stride) of the image (the subsampling is anchored at the image
 * origin, so overlapping regions share their samples); region [x0, x1) -> [ceil(x0/s), ceil(x1/s)).
 * Flow grid: pixel (fx, fy) of the flow field at scale fs; region [x0, x1) -> [floor(x0 fs), ceil(x1 fs))
 * clipped to the flow field.
 *
 * Distances: with c the region's histogram and q the reference, both normalised, the Bhattacharyya
 * distance sqrt(1 - sum sqrt(c_n q_n)) (Eq. 3.10, = cv2.compareHist HISTCMP_BHATTACHARYYA) is computed
 * as sqrt(0.5 sum (sqrt(c_n) - sqrt(q_n))^2), equal for normalised histograms, and free of the
 * cancellation that 1 - sum loses in float32 when the histograms are close. The bins where q is 0
 * add sum c_n = (C - counted) / C over them, from exact integer counts. An empty region (no
 * foreground pixel, no flow vector over the minimum, no reference, no reference direction) gives 1.
 *
 * Defines: NB (colour bins), COLOUR_CHANNELS (padded), BIN_T (uchar or ushort), COLOUR_T (ushort or
 * uint) and COLOUR_WRAP (1 for ushort), NBF (flow direction bins), FLOW_CHANNELS (padded), CHUNK
 * (channels per work-item of the integral kernels).
 */
#include "mhtrack.h"

#define TILE_INTS 9 /* camera, gx0, gy0, gw, gh (grid cells), offset (elements), channel list, K, target */
#define COLOUR_STRIDE(K) (((K) + CHUNK) / CHUNK * CHUNK) /* K + 1 channels rounded up to CHUNK */

/* ---------------------------------------------------------------------------------------------- */
/* Integral histograms. Work-item (chunk, tile) builds channels [chunk * CHUNK, +CHUNK) of one tile in
 * one pass: row y = row y - 1 + the running row histogram, a cell's CHUNK channels one vector; the
 * rows of a tile depend on each other, so a tile is one sequence. */

/* With `n_masked` > 0, a pixel whose cell of the occlusion raster `labels` (M x cells_y x cells_x, the
 * image downscaled by `downscale`, see kernels/occlusion.cl) shows a target s < n_masked with
 * masked[target * n_masked + s] set (target: the tile's) is left out: another person's pixels are not
 * evidence of this one's appearance. */
#if CHUNK != 16
#error "the colour integral works on 16 channels a work-item (vector types)"
#endif
#define VECTOR16_(type) type##16
#define VECTOR16(type) VECTOR16_(type)
#define AS16_(type) as_##type##16
#define AS16(type) AS16_(type)
typedef VECTOR16(COLOUR_T) colour16;
#define ELEMENTS16(a) (a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], \
                       a[8], a[9], a[10], a[11], a[12], a[13], a[14], a[15])

__kernel void colour_integral(__global const BIN_T *bins, const int width, const int height,
                              const int stride, const int no_bin,
                              __global const int *tiles, const int n_tiles,
                              __global const int *channel_bins, __global COLOUR_T *integral,
                              const int n_masked, __global const uchar *masked, __global const int *labels,
                              const int cells_x, const int cells_y, const int downscale)
{
    const int chunk = get_global_id(0), t = get_global_id(1);
    if (t >= n_tiles)
        return;
    __global const int *tile = tiles + t * TILE_INTS;
    const int cam = tile[0], gx0 = tile[1], gy0 = tile[2], gw = tile[3], gh = tile[4], K = tile[7];
    const int channels = COLOUR_STRIDE(K), c0 = chunk * CHUNK;
    if (c0 >= channels)
        return;
    /* the bin each channel counts: a reference bin, NB for the total, -1 (nothing) for padding */
    COLOUR_T counts_bin[CHUNK];
    for (int k = 0; k < CHUNK; ++k) {
        const int c = c0 + k;
        counts_bin[k] = (COLOUR_T)(c < K ? channel_bins[tile[6] + c] : (c == K ? NB : -1));
    }
    /* One cell's 16 channels are one vector: a tile starts at a multiple of 16 elements (every
     * tile's size is), so they are aligned. Spelled out as vectors, and without builtin calls,
     * since PoCL's compiler left the channel loop scalar (2.5x slower). Comparisons give all ones
     * where true, and subtracting all ones adds one (wrapping, as the ushort sums do anyway). */
    const colour16 bin_of_channel = (colour16)ELEMENTS16(counts_bin);
    const colour16 counts_all = AS16(COLOUR_T)(bin_of_channel == (colour16)(NB));
    __global colour16 *out = (__global colour16 *)(integral + tile[5] + c0);
    const int per_cell = channels / CHUNK, row = (gw + 1) * per_cell;
    for (int x = 0; x <= gw; ++x)
        out[x * per_cell] = (colour16)(0);
    __global const BIN_T *image = bins + (size_t)cam * width * height;
    const int target = tile[8];
    __global const uchar *target_masked = masked + (n_masked ? target * n_masked : 0);
    for (int y = 0; y < gh; ++y) {
        __global const BIN_T *src = image + (size_t)(gy0 + y) * stride * width + (size_t)gx0 * stride;
        /* (no raster is bound without n_masked: stay at its start) */
        __global const int *label_row =
            labels + (n_masked ? ((size_t)cam * cells_y + (gy0 + y) * stride / downscale) * cells_x : 0);
        __global const colour16 *prev = out + y * row;
        __global colour16 *cur = out + (y + 1) * row;
        colour16 acc = (colour16)(0);
        cur[0] = acc;
        for (int x = 0; x < gw; ++x) {
            const int b = src[x * stride];
            int valid = b < NB && b != no_bin;
            if (n_masked) {
                const int shown = label_row[(gx0 + x) * stride / downscale];
                valid &= shown < 0 || shown >= n_masked || !target_masked[shown];
            }
            const colour16 counted = AS16(COLOUR_T)(bin_of_channel == (colour16)((COLOUR_T)b)) | counts_all;
            acc -= counted & (colour16)(valid ? (COLOUR_T)(-1) : (COLOUR_T)(0));
            const int cell = (x + 1) * per_cell;
            cur[cell] = prev[cell] + acc;
        }
    }
}

#define FLOW_UNIT 65536.0f

/* Direction bin k is centred on the image direction k * 2 pi / NBF (u right, v down); a vector goes
 * to the bin whose centre direction (cos, sin in `directions`, 2 x NBF) has the largest dot product
 * with it: the nearest centre, without a call to atan2 per vector. */
__kernel void flow_integral(__global const float *flow, const int flow_width, const int flow_height,
                            const float min_magnitude, __global const float *directions,
                            __global const int *tiles, const int n_tiles, __global long *integral)
{
    const int chunk = get_global_id(0), t = get_global_id(1);
    if (chunk * CHUNK >= FLOW_CHANNELS || t >= n_tiles)
        return;
    __global const int *tile = tiles + t * TILE_INTS;
    const int cam = tile[0], gx0 = tile[1], gy0 = tile[2], gw = tile[3], gh = tile[4];
    const int c0 = chunk * CHUNK;
    __global long *out = integral + tile[5] + c0;
    const int row = (gw + 1) * FLOW_CHANNELS;
    float dir_u[NBF], dir_v[NBF];
    for (int k = 0; k < NBF; ++k) {
        dir_u[k] = directions[k];
        dir_v[k] = directions[NBF + k];
    }
    for (int x = 0; x <= gw; ++x)
        for (int k = 0; k < CHUNK; ++k)
            out[x * FLOW_CHANNELS + k] = 0;
    __global const float *field = flow + (size_t)cam * flow_width * flow_height * 2;
    for (int y = 0; y < gh; ++y) {
        __global const float *src = field + ((size_t)(gy0 + y) * flow_width + gx0) * 2;
        __global const long *prev = out + y * row;
        __global long *cur = out + (y + 1) * row;
        long acc[CHUNK];
        for (int k = 0; k < CHUNK; ++k) {
            acc[k] = 0;
            cur[k] = 0;
        }
        for (int x = 0; x < gw; ++x) {
            const float u = src[2 * x], v = src[2 * x + 1];
            const float magnitude = sqrt(u * u + v * v);
            const int valid = magnitude >= min_magnitude;  /* also false for NaN */
            int bin = 0;
            float best = dir_u[0] * u + dir_v[0] * v;
            for (int k = 1; k < NBF; ++k) {
                const float dot = dir_u[k] * u + dir_v[k] * v;
                bin = dot > best ? k : bin;
                best = dot > best ? dot : best;
            }
            bin = valid ? bin : -1;
            const long weight = (long)(fmin(magnitude, 1e6f) * FLOW_UNIT + 0.5f);
            const long one = valid;
            const int cell = (x + 1) * FLOW_CHANNELS;
            for (int k = 0; k < CHUNK; ++k) {
                acc[k] += (c0 + k == bin ? weight : 0) + (c0 + k == NBF ? one : 0);
                cur[cell + k] = prev[cell + k] + acc[k];
            }
        }
    }
}

/* ---------------------------------------------------------------------------------------------- */
/* Region lookups: one work-item per (hypothesis, camera); every work-item does the same amount of
 * work whatever its region's size, so regions of very different sizes keep all cores busy. */

/* The region's rectangle in a tile's integral: offsets of the 4 corner cells; 0 if it holds no cell. */
inline int tile_corners(__global const int *tile, int gx0, int gy0, int gx1, int gy1, int channels,
                        int *i11, int *i01, int *i10, int *i00)
{
    const int tx0 = tile[1], ty0 = tile[2], gw = tile[3], gh = tile[4];
    const int ry0 = max(gy0, ty0) - ty0, ry1 = min(gy1, ty0 + gh) - ty0;
    const int rx0 = gx0 - tx0, rx1 = gx1 - tx0;
    if (ry0 >= ry1 || rx0 >= rx1)
        return 0;
    const int row = gw + 1;
    *i11 = tile[5] + (ry1 * row + rx1) * channels;
    *i01 = tile[5] + (ry0 * row + rx1) * channels;
    *i10 = tile[5] + (ry1 * row + rx0) * channels;
    *i00 = tile[5] + (ry0 * row + rx0) * channels;
    return 1;
}

__kernel void colour_distance(__global const int *regions, const int n_hypotheses, const int n_cameras,
                              __global const int *target_of, const int stride,
                              __global const int *tile_of_window, __global const int *tiles,
                              __global const COLOUR_T *integral,
                              __global const float *sqrt_reference, /* T x M x NB, sqrt of normalised */
                              __global const int *reference_valid,  /* T x M */
                              __global const int *window_channels,  /* T x M x 2: list offset, K */
                              __global const int *channel_bins,
                              const int first, const int last,
                              __global int *accumulator,            /* P x M x COLOUR_CHANNELS */
                              __global float *distance, __global int *pixels)
{
    const int gid = get_global_id(0);
    if (gid >= n_hypotheses * n_cameras)
        return;
    const int p = gid / n_cameras, m = gid - p * n_cameras;
    const int window = target_of[p] * n_cameras + m;
    const int4 r = vload4(gid, regions);
    const int gx0 = (r.x + stride - 1) / stride, gx1 = (r.z + stride - 1) / stride;
    const int gy0 = (r.y + stride - 1) / stride, gy1 = (r.w + stride - 1) / stride;
    const int t = tile_of_window[window];
    const int K = window_channels[2 * window + 1];
    __global const int *bin_of = channel_bins + window_channels[2 * window];
    int i11 = 0, i01 = 0, i10 = 0, i00 = 0;
    const int inside = t >= 0 && tile_corners(tiles + t * TILE_INTS, gx0, gy0, gx1, gy1, COLOUR_STRIDE(K),
                                              &i11, &i01, &i10, &i00);
    __global int *acc = accumulator + (size_t)gid * COLOUR_CHANNELS;
    /* Where the region holds no cell of this launch's tile, all four corners are one cell: the lookups
     * give 0 and the loops below need no branch. */
    if (!inside)
        i11 = i01 = i10 = i00 = 0;
#if COLOUR_WRAP
#define WRAP(c) ((c) & 0xFFFF)
#else
#define WRAP(c) (c)
#endif
#define COUNT(n) (WRAP((int)integral[i11 + (n)] - (int)integral[i01 + (n)] - (int)integral[i10 + (n)] \
                       + (int)integral[i00 + (n)]) + (first ? 0 : acc[n]))
    if (!last) {
        for (int j = 0; j <= K; ++j)
            acc[j] = COUNT(j);
        return;
    }
    const int total = COUNT(K);
    pixels[gid] = total;
    if (total == 0 || !reference_valid[window]) {
        distance[gid] = 1.0f;
        return;
    }
    const float inv_total = 1.0f / (float)total;
    __global const float *q = sqrt_reference + (size_t)window * NB;
    /* 4 channels at a time: the four corner rows are contiguous, so these are plain vector loads. */
    float4 sum4 = (float4)(0.0f);
    int4 counted4 = (int4)(0);
    int j = 0;
    for (; j + 4 <= K; j += 4) {
        int4 c = WRAP(convert_int4(vload4(0, integral + i11 + j)) - convert_int4(vload4(0, integral + i01 + j))
                      - convert_int4(vload4(0, integral + i10 + j)) + convert_int4(vload4(0, integral + i00 + j)));
        if (!first)
            c += vload4(0, acc + j);
        counted4 += c;
        const float4 qj = (float4)(q[bin_of[j]], q[bin_of[j + 1]], q[bin_of[j + 2]], q[bin_of[j + 3]]);
        const float4 d = sqrt(convert_float4(c) * inv_total) - qj;
        sum4 += d * d;
    }
    float sum = sum4.x + sum4.y + sum4.z + sum4.w;
    int counted = counted4.x + counted4.y + counted4.z + counted4.w;
    for (; j < K; ++j) {
        const int c = COUNT(j);
        counted += c;
        const float d = sqrt((float)c * inv_total) - q[bin_of[j]];
        sum += d * d;
    }
#undef COUNT
#undef WRAP
    sum += (float)(total - counted) * inv_total;  /* the bins outside the reference's support */
    distance[gid] = sqrt(0.5f * sum);
}

__kernel void flow_distance(__global const int *regions, const int n_hypotheses, const int n_cameras,
                            __global const int *target_of, const float flow_scale,
                            const int flow_width, const int flow_height,
                            __global const int *tile_of_window, __global const int *tiles,
                            __global const long *integral,
                            __global const float *motion_px,  /* P x M x 2: reference motion */
                            const int first, const int last,
                            __global long *accumulator,       /* P x M x FLOW_CHANNELS */
                            __global float *distance, __global int *vectors)
{
    const int gid = get_global_id(0);
    if (gid >= n_hypotheses * n_cameras)
        return;
    const int p = gid / n_cameras, m = gid - p * n_cameras;
    const int window = target_of[p] * n_cameras + m;
    const int4 r = vload4(gid, regions);
    const int fx0 = (int)clamp(floor((float)r.x * flow_scale), 0.0f, (float)flow_width);
    const int fx1 = (int)clamp(ceil((float)r.z * flow_scale), 0.0f, (float)flow_width);
    const int fy0 = (int)clamp(floor((float)r.y * flow_scale), 0.0f, (float)flow_height);
    const int fy1 = (int)clamp(ceil((float)r.w * flow_scale), 0.0f, (float)flow_height);
    const int t = tile_of_window[window];
    int i11 = 0, i01 = 0, i10 = 0, i00 = 0;
    const int inside = r.x < r.z && r.y < r.w && t >= 0
        && tile_corners(tiles + t * TILE_INTS, fx0, fy0, fx1, fy1, FLOW_CHANNELS, &i11, &i01, &i10, &i00);
    __global long *acc = accumulator + (size_t)gid * FLOW_CHANNELS;
    if (!inside)
        i11 = i01 = i10 = i00 = 0;
#define SUM(n) (integral[i11 + (n)] - integral[i01 + (n)] - integral[i10 + (n)] + integral[i00 + (n)] \
                + (first ? 0 : acc[n]))
    if (!last) {
        for (int n = 0; n <= NBF; ++n)
            acc[n] = SUM(n);
        return;
    }
    const int count = (int)SUM(NBF);
    vectors[gid] = count;
    long total = 0;
    for (int n = 0; n < NBF; ++n)
        total += SUM(n);
    const float2 motion = vload2(gid, motion_px);
    if (count == 0 || total <= 0 || (motion.x == 0.0f && motion.y == 0.0f)) {
        distance[gid] = 1.0f;
        return;
    }
    /* Reference: the direction of the projected velocity, soft-assigned linearly between the two
     * nearest bin centres (so that F varies smoothly with the direction). */
    const float a = atan2(motion.y, motion.x) * (NBF / (2.0f * M_PI_F));
    const float fa = floor(a);
    const float frac = a - fa;
    int k0 = (int)fa % NBF;
    k0 = k0 < 0 ? k0 + NBF : k0;
    const int k1 = k0 + 1 == NBF ? 0 : k0 + 1;
    const float inv_total = 1.0f / (float)total;
    float sum = 0.0f;
    for (int n = 0; n < NBF; ++n) {
        const float ref = n == k0 ? 1.0f - frac : (n == k1 ? frac : 0.0f);
        const float d = sqrt((float)SUM(n) * inv_total) - sqrt(ref);
        sum += d * d;
    }
#undef SUM
    distance[gid] = sqrt(0.5f * sum);
}
