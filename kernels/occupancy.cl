/* Occupancy (thesis §3.5.3): the integral image of each camera's foreground mask and the
 * foreground fraction of many axis-aligned rectangles per camera.
 *
 * The mask is bgsub's: 255 is foreground; shadows (127) and background (0) are not.
 * integral[c][y][x] (M planes of (H + 1) x (W + 1) int32) is the number of foreground pixels
 * (x', y') of camera c with x' < x and y' < y: row 0 and column 0 are zero, as cv2.integral.
 * Two passes: prefix sums along each row, then down each column, each work-item walking its
 * line(s) with 8-wide vector loads (PoCL does not vectorise a loop inside a work-item across
 * work-items; explicit vectors do the job on CPUs and are plain wide loads on GPUs).
 */

#define FOREGROUND_VALUE 255
#define CHUNK 8

#include "vec8.h"

/* Row prefix sums: one work-item per (row, camera), 8 mask bytes per load. Row 0 and column 0
 * of the integral are written as zero here. */
__kernel void integral_rows(__global const uchar *mask,   /* M * H * W */
                            __global int *integral,       /* M * (H + 1) * (W + 1) */
                            const int width, const int height)
{
    const int y = get_global_id(0);
    const int cam = get_global_id(1);
    if (y > height)
        return;
    const int stride = width + 1;
    __global int *out = integral + ((size_t)cam * (height + 1) + y) * stride;
    out[0] = 0;
    if (y == 0) {
        for (int x = 1; x <= width; ++x)
            out[x] = 0;
        return;
    }
    __global const uchar *row = mask + ((size_t)cam * height + (y - 1)) * width;
    int sum = 0;
    int x = 0;
    for (; x + CHUNK <= width; x += CHUNK) {
        int8 prefix = convert_int8(MHT_LOAD8(uchar8, row + x) == (uchar8)(FOREGROUND_VALUE)) & 1;
        /* inclusive scan of 8 lanes in three shifted adds */
        prefix += (int8)(0, prefix.s0, prefix.s1, prefix.s2, prefix.s3, prefix.s4, prefix.s5, prefix.s6);
        prefix += (int8)(0, 0, prefix.s0, prefix.s1, prefix.s2, prefix.s3, prefix.s4, prefix.s5);
        prefix += (int8)(0, 0, 0, 0, prefix.s0, prefix.s1, prefix.s2, prefix.s3);
        prefix += sum;
        sum = prefix.s7;
        MHT_STORE8(out + 1 + x, prefix);
    }
    for (; x < width; ++x) {
        sum += row[x] == FOREGROUND_VALUE;
        out[x + 1] = sum;
    }
}

/* Column prefix sums of the row sums: one work-item per 8 adjacent columns (1..W) of a camera,
 * walking down the rows with vector loads. */
__kernel void integral_columns(__global int *integral, const int width, const int height)
{
    const int x = 1 + CHUNK * get_global_id(0);
    const int cam = get_global_id(1);
    if (x > width)
        return;
    const int stride = width + 1;
    __global int *plane = integral + (size_t)cam * (height + 1) * stride;
    if (x + CHUNK - 1 <= width) {
        int8 sum = (int8)(0);
        for (int y = 1; y <= height; ++y) {
            __global int *line = plane + (size_t)y * stride + x;
            sum += MHT_LOAD8(int8, line);
            MHT_STORE8(line, sum);
        }
    } else {
        for (int c = x; c <= width; ++c) {
            int sum = 0;
            for (int y = 1; y <= height; ++y) {
                sum += plane[(size_t)y * stride + c];
                plane[(size_t)y * stride + c] = sum;
            }
        }
    }
}

/* rects[c * count + j] = (x0, y0, x1, y1): pixels x0 <= x < x1, y0 <= y < y1 of camera c,
 * clipped to the image. Writes the foreground count, the clipped area (pixels) and their
 * ratio (0 for an empty rectangle). */
__kernel void rect_occupancy(__global const int4 *rects,
                             __global const int *integral,
                             __global int *foreground,
                             __global int *area,
                             __global float *fraction,
                             const int count, const int width, const int height)
{
    const int j = get_global_id(0);
    const int cam = get_global_id(1);
    if (j >= count)
        return;
    const size_t r = (size_t)cam * count + j;
    const int4 box = rects[r];
    const int x0 = clamp(box.x, 0, width), x1 = clamp(box.z, 0, width);
    const int y0 = clamp(box.y, 0, height), y1 = clamp(box.w, 0, height);
    const int empty = x1 <= x0 || y1 <= y0;
    const int stride = width + 1;
    __global const int *plane = integral + (size_t)cam * (height + 1) * stride;
    const int fg = plane[y1 * stride + x1] - plane[y0 * stride + x1] - plane[y1 * stride + x0]
                 + plane[y0 * stride + x0];
    const int pixels = empty ? 0 : (x1 - x0) * (y1 - y0);
    foreground[r] = empty ? 0 : fg;
    area[r] = pixels;
    fraction[r] = empty ? 0.0f : (float)fg / (float)pixels;
}
