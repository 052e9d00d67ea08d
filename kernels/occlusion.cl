/* Occlusion test (thesis §3.5.4, Fig. 3.7): the targets' projected regions are painted into a label
 * raster per camera from the farthest target to the nearest, each overwriting what lies behind it;
 * a target's visible fraction is the share of its region's cells that still carry its label.
 *
 * Painting far-to-near leaves in each cell the nearest target whose region covers it: the covering
 * target of smallest camera distance; on equal distances the higher target index (it is painted
 * later in a stable far-to-near order).
 * The raster has ceil(W / downscale) x ceil(H / downscale) cells; a region [x0, x1) x [y0, y1) covers
 * the cells it touches: [floor(x0 / ds), ceil(x1 / ds)) x [floor(y0 / ds), ceil(y1 / ds)).
 * Regions come from kernels/project.cl (targets x cameras); flagged targets have empty regions: they
 * paint nothing and their visible fraction is 0.
 */
#include "mhtrack.h"

inline int4 cell_rect(__global const int *regions, int i, int ds)
{
    const int x0 = regions[4 * i], y0 = regions[4 * i + 1], x1 = regions[4 * i + 2], y1 = regions[4 * i + 3];
    return (int4)(x0 / ds, y0 / ds, (x1 + ds - 1) / ds, (y1 + ds - 1) / ds);
}

/* One work-item per raster row (dimension 1 is the camera) paints the targets' spans in that row in
 * target order, keeping in each cell the nearer target (z-buffer on the painted target's distance):
 * the cost is the painted area, not cells x targets, and every row belongs to one work-item.
 * The same work-item writes the union mask of the image rows its raster row covers (255 inside any
 * target's region): where the background update must not learn (thesis §4.5.4); only when
 * write_union_mask is set, since it costs as much as the raster (the tracker's tests skip it). */
__kernel void label_raster(__global const int *regions,    /* T x M x 4 */
                           __global const float *distance,  /* T x M, metres */
                           const int n_targets, const int n_cameras,
                           const int cells_x, const int cells_y, const int downscale,
                           const int width, const int height, const int write_union_mask,
                           __global int *labels,            /* M x cells_y x cells_x, -1 = none */
                           __global uchar *union_mask)      /* M x H x W */
{
    const int cy = get_global_id(0), m = get_global_id(1);
    if (cy >= cells_y || m >= n_cameras)
        return;
    __global int *row = labels + (m * cells_y + cy) * cells_x;
    for (int x = 0; x < cells_x; ++x)
        row[x] = -1;
    for (int t = 0; t < n_targets; ++t) {
        const int i = t * n_cameras + m;
        const int4 r = cell_rect(regions, i, downscale);
        if (cy < r.y || cy >= r.w)
            continue;
        const float d = distance[i];
        for (int x = r.x; x < r.z; ++x) {
            const int shown = row[x];
            if (shown < 0 || d <= distance[shown * n_cameras + m])
                row[x] = t;
        }
    }
    if (!write_union_mask)
        return;
    const int y_end = min((cy + 1) * downscale, height);
    for (int y = cy * downscale; y < y_end; ++y) {
        __global uchar *mask = union_mask + ((size_t)m * height + y) * width;
        for (int x = 0; x < width; ++x)
            mask[x] = 0;
        for (int t = 0; t < n_targets; ++t) {
            __global const int *r = regions + 4 * (t * n_cameras + m);
            if (y >= r[1] && y < r[3])
                for (int x = r[0]; x < r[2]; ++x)
                    mask[x] = 255;
        }
    }
}

/* One work-group per (target, camera): its cells that show its label, over all its cells. */
__kernel void visible_fraction(__global const int *labels, __global const int *regions,
                               const int n_cameras, const int cells_x, const int cells_y, const int downscale,
                               __global float *fraction,  /* T x M */
                               __local int *partial)      /* local size ints */
{
    const int i = get_group_id(0);
    const int t = i / n_cameras, m = i - t * n_cameras;
    const int lid = get_local_id(0), size = get_local_size(0);
    const int4 r = cell_rect(regions, i, downscale);
    const int w = max(r.z - r.x, 0), h = max(r.w - r.y, 0);
    __global const int *raster = labels + m * cells_y * cells_x;
    int visible = 0;
    for (int k = lid; k < w * h; k += size) {
        const int y = r.y + k / w, x = r.x + k % w;
        visible += raster[y * cells_x + x] == t;
    }
    partial[lid] = visible;
    barrier(CLK_LOCAL_MEM_FENCE);
    if (lid == 0) {
        int total = 0;
        for (int k = 0; k < size; ++k)
            total += partial[k];
        fraction[i] = w * h > 0 ? (float)total / (float)(w * h) : 0.0f;
    }
}
