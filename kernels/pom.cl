/* Probabilistic Occupancy Map (Fleuret et al., PAMI 2008): mean-field iterations of the floor
 * cells' occupancy q given each view's foreground B, all on the device.
 *
 * Per camera the synthetic image is S = 1 - G, with G = prod_k (1 - q_k A_k) the probability that
 * a pixel is covered by no cell's box A_k. G is built in the log domain, where it is a sum of
 * rectangles: every strip of a cell adds log(1 - q_k) over its pixels, which is four signed
 * corners in a difference image and two prefix sums. The corners of each pixel are listed once
 * per grid (CSR: corner_start, corner_cell), so the difference image is gathered, not scattered:
 * no atomics, and the same sums in the same order on every device.
 *
 * One iteration is four kernels:
 *   absence_rows      difference image gathered and summed along each row      (h rows x M)
 *   absence_columns   down each column: log G, G, B G, and their column sums   (w / 8 x M)
 *   absence_integral  row sums of those: the integral image of (G, B G)        (h + 1 rows x M)
 *   update_occupancy  each cell's change of distance when present or absent,
 *                     and its damped update                                    (K cells)
 *
 * With N = sum B, A = h w pixels, SG = sum G, SBG = sum B G, the distance of a view is
 *   Psi = |B (1 - S) + (1 - B) S| / (|S| + noise A) = (A - N - SG + 2 SBG) / (A (1 + noise) - SG).
 * Cell k present sets G = 0 on A_k; absent divides it there by 1 - q_k. With g and h the sums of
 * G and B G over A_k, present: SG - g, SBG - h; absent: SG + r g, SBG + r h, r = q_k / (1 - q_k).
 */

#define Q_MIN 1e-6f
#define CHUNK 8

#include "vec8.h"

/* foreground[c][y][x] (M x h x w float) = the share of foreground pixels in the block x block
 * tile of camera c, from its full-resolution integral image (M x (H + 1) x (W + 1) int32). */
__kernel void block_foreground(__global const int *mask_integral,
                               __global float *foreground,
                               const int width, const int height, const int block,
                               const int w, const int h)
{
    const int x = get_global_id(0);
    const int y = get_global_id(1);
    const int cam = get_global_id(2);
    if (x >= w || y >= h)
        return;
    const int stride = width + 1;
    __global const int *plane = mask_integral + (size_t)cam * (height + 1) * stride;
    const int x0 = x * block, x1 = min(x0 + block, width);
    const int y0 = y * block, y1 = min(y0 + block, height);
    const int fg = plane[y1 * stride + x1] - plane[y0 * stride + x1] - plane[y1 * stride + x0]
                 + plane[y0 * stride + x0];
    foreground[((size_t)cam * h + y) * w + x] = (float)fg / (float)((x1 - x0) * (y1 - y0));
}

/* foreground_total[c] = the sum of camera c's block foreground: one work-item per camera, once
 * per frame set. */
__kernel void foreground_total(__global const float *foreground, __global float *total,
                               const int pixels, const int cameras)
{
    const int cam = get_global_id(0);
    if (cam >= cameras)
        return;
    __global const float *plane = foreground + (size_t)cam * pixels;
    float sum = 0.0f;
    for (int i = 0; i < pixels; ++i)
        sum += plane[i];
    total[cam] = sum;
}

/* log_row[c][y][x] = sum over x' <= x of the difference image at (x', y): the signed
 * log-absences of the strip corners listed for each pixel. corner_cell holds (cell + 1) for a
 * top-left or bottom-right corner and -(cell + 1) for the other two. */
__kernel void absence_rows(__global const int *corner_start,   /* M * h * w + 1 */
                           __global const int *corner_cell,
                           __global const float *log_absence,  /* K: log(1 - q_k) */
                           __global float *log_row,            /* M * h * w */
                           const int w, const int h)
{
    const int y = get_global_id(0);
    const int cam = get_global_id(1);
    if (y >= h)
        return;
    const size_t row = ((size_t)cam * h + y) * w;
    float sum = 0.0f;
    for (int x = 0; x < w; ++x) {
        const int end = corner_start[row + x + 1];
        for (int e = corner_start[row + x]; e < end; ++e) {
            const int code = corner_cell[e];
            const float value = log_absence[abs(code) - 1];
            sum += code > 0 ? value : -value;
        }
        log_row[row + x] = sum;
    }
}

/* Down each column: log G is the running sum of log_row; col_g and col_bg hold the running sums
 * of G and of B G (column prefix sums, inclusive). One work-item per 8 adjacent columns, with
 * vector loads and a vector exp (PoCL does not vectorise across work-items that each walk a loop;
 * on GPUs these are wide loads), the last partial group column by column. */
__kernel void absence_columns(__global const float *log_row,
                              __global const float *foreground,
                              __global float *col_g,
                              __global float *col_bg,
                              const int w, const int h)
{
    const int x = CHUNK * get_global_id(0);
    const int cam = get_global_id(1);
    if (x >= w)
        return;
    const size_t plane = (size_t)cam * h * w;
    if (x + CHUNK <= w) {
        float8 log_g = (float8)(0.0f), sum_g = (float8)(0.0f), sum_bg = (float8)(0.0f);
        for (int y = 0; y < h; ++y) {
            const size_t i = plane + (size_t)y * w + x;
            log_g += MHT_LOAD8(float8, log_row + i);
            const float8 g = exp(log_g);
            sum_g += g;
            sum_bg += MHT_LOAD8(float8, foreground + i) * g;
            MHT_STORE8(col_g + i, sum_g);
            MHT_STORE8(col_bg + i, sum_bg);
        }
        return;
    }
    for (int c = x; c < w; ++c) {
        float log_g = 0.0f, sum_g = 0.0f, sum_bg = 0.0f;
        for (int y = 0; y < h; ++y) {
            const size_t i = plane + (size_t)y * w + c;
            log_g += log_row[i];
            const float g = exp(log_g);
            sum_g += g;
            sum_bg += foreground[i] * g;
            col_g[i] = sum_g;
            col_bg[i] = sum_bg;
        }
    }
}

/* ii[c][y][x] (M x (h + 1) x (w + 1) float2) = the sums of G (.x) and of B G (.y) over pixels
 * x' < x, y' < y (row and column 0 zero, as cv2.integral), from the column sums: the update reads
 * both at each corner, one load. */
__kernel void absence_integral(__global const float *col_g,
                               __global const float *col_bg,
                               __global float2 *ii,
                               const int w, const int h)
{
    const int y = get_global_id(0);
    const int cam = get_global_id(1);
    if (y > h)
        return;
    const int stride = w + 1;
    __global float2 *out = ii + ((size_t)cam * (h + 1) + y) * stride;
    out[0] = (float2)(0.0f);
    if (y == 0) {
        for (int x = 1; x <= w; ++x)
            out[x] = (float2)(0.0f);
        return;
    }
    __global const float *in_g = col_g + ((size_t)cam * h + (y - 1)) * w;
    __global const float *in_bg = col_bg + ((size_t)cam * h + (y - 1)) * w;
    float2 sum = (float2)(0.0f);
    for (int x = 0; x < w; ++x) {
        sum += (float2)(in_g[x], in_bg[x]);
        out[x + 1] = sum;
    }
}

static float2 rect_sum(__global const float2 *plane, const int stride, const int4 r)
{
    return plane[r.w * stride + r.z] - plane[r.y * stride + r.z] - plane[r.w * stride + r.x]
         + plane[r.y * stride + r.x];
}

/* The damped mean-field update of every cell k from the integral images of this iteration.
 * strips[(c * K + k) * S + s] are cell k's strips in camera c at the block resolution, clipped to
 * the image, empty ones as x1 <= x0 or y1 <= y0. Only the cameras with views[c] != 0 count (a view
 * being rebuilt gives no evidence either way). A cell with fixed[k] != 0 keeps its q. Writes q,
 * log(1 - q) for the next iteration, and |change| of q. */
__kernel void update_occupancy(__global const int4 *strips,
                               __global const float2 *ii,
                               __global const float *foreground_total,
                               __global const uchar *views,
                               __global const uchar *fixed,
                               __global float *q,
                               __global float *log_absence,
                               __global float *change,
                               const int cells, const int cameras, const int n_strips,
                               const int w, const int h,
                               const float log_prior_ratio, const float inv_sigma,
                               const float damping, const float noise)
{
    const int k = get_global_id(0);
    if (k >= cells)
        return;
    const float qk = q[k];
    if (fixed[k]) {
        change[k] = 0.0f;
        return;
    }
    const float r = qk / (1.0f - qk);
    const int stride = w + 1;
    const float pixels = (float)(w * h);
    float total = 0.0f;
    for (int c = 0; c < cameras; ++c) {
        if (!views[c])
            continue;
        __global const float2 *plane = ii + (size_t)c * (h + 1) * stride;
        float2 sums = (float2)(0.0f);
        for (int s = 0; s < n_strips; ++s) {
            const int4 box = strips[((size_t)c * cells + k) * n_strips + s];
            if (box.z <= box.x || box.w <= box.y)
                continue;
            sums += rect_sum(plane, stride, box);
        }
        const float g = sums.x, bg = sums.y;
        if (g <= 0.0f)
            continue;  /* the cell's box is not in this view, or wholly explained already */
        const float2 whole = plane[h * stride + w];
        const float sum_g = whole.x, sum_bg = whole.y;
        const float num = pixels - foreground_total[c] - sum_g + 2.0f * sum_bg;
        const float den = pixels * (1.0f + noise) - sum_g;
        const float step = g - 2.0f * bg;
        total += (num + step) / (den + g) - (num - r * step) / (den - r * g);
    }
    const float fresh = 1.0f / (1.0f + exp(log_prior_ratio + total * inv_sigma));
    const float next = clamp(damping * qk + (1.0f - damping) * fresh, Q_MIN, 1.0f - Q_MIN);
    q[k] = next;
    log_absence[k] = log(1.0f - next);
    change[k] = fabs(next - qk);
}
