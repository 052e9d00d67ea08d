/* Pixels claimed by other targets (an addition to the thesis's occlusion test, §3.5.4; the rules are
 * in mhtrack/tracking/claimed.py, whose claimed_fraction is the CPU reference of these kernels).
 *
 * The occlusion raster (kernels/occlusion.cl) shows in each cell the nearest target whose region
 * covers it. For every hypothesis region and camera, claimed_counts counts the region's cells that
 * show a target other than its owner, of those a table marks for the owner, and optionally only
 * targets nearer to the camera than the hypothesis. Every cell that shows target t lies in the
 * cells t's region touches, its window; claimed_tables builds one summed-area table of "shows t"
 * per (target, camera) window, so that a region costs four lookups per target it may meet, whatever
 * its size.
 *
 * Cells: a region [x0, x1) x [y0, y1) in pixels (non-negative, as kernels/project.cl clips them)
 * touches the cells [x0 / ds, ceil(x1 / ds)) x [y0 / ds, ceil(y1 / ds)), clipped to the raster.
 * A window w = t * M + m is given as clipped cells cx0, cy0, cx1, cy1 (an empty one has cx1 <= cx0
 * or cy1 <= cy0); its table holds (height + 1) x (width + 1) ints from tables[offsets[w]], a row
 * and a column of zeros ahead.
 */

/* One work-group per window: its work-items take the rows, then the columns of the table. */
__kernel void claimed_tables(__global const int *labels,    /* M x cells_y x cells_x, -1 = none */
                             __global const int *windows,   /* T x M x 4 */
                             __global const int *offsets,   /* T x M */
                             const int n_cameras, const int cells_x, const int cells_y,
                             __global int *tables)
{
    const int w = get_group_id(0);
    const int t = w / n_cameras, m = w - t * n_cameras;
    const int lid = get_local_id(0), size = get_local_size(0);
    const int x0 = windows[4 * w], y0 = windows[4 * w + 1];
    const int width = max(windows[4 * w + 2] - x0, 0), height = max(windows[4 * w + 3] - y0, 0);
    const int stride = width + 1;
    __global int *table = tables + offsets[w];
    __global const int *raster = labels + m * cells_y * cells_x;
    for (int x = lid; x < stride; x += size)
        table[x] = 0;
    for (int y = lid; y < height; y += size) {
        __global int *row = table + (y + 1) * stride;
        __global const int *shown = raster + (y0 + y) * cells_x + x0;
        int sum = 0;
        row[0] = 0;
        for (int x = 0; x < width; ++x) {
            sum += shown[x] == t;
            row[x + 1] = sum;
        }
    }
    barrier(CLK_GLOBAL_MEM_FENCE);
    for (int x = lid; x < width; x += size) {
        __global int *column = table + x + 1;
        for (int y = 1; y <= height; ++y)
            column[y * stride] += column[(y - 1) * stride];
    }
}

/* One work-item per (hypothesis, camera). counted: n_owners x n_targets bytes, non-zero where the
 * owner's cells of that target count (the host clears the owner's own column); an owner at
 * n_owners or beyond counts nothing. Writes the count, the count of those targets only that are
 * nearer to the camera than the hypothesis (they hide whoever stands there), and the region's
 * cells: out holds the three P x M planes in that order. */
__kernel void claimed_counts(__global const int *regions,        /* P x M x 4, pixels */
                             __global const float *depth,        /* P x M, metres */
                             __global const int *owner,          /* P */
                             __global const uchar *counted,      /* n_owners x n_targets */
                             __global const int *windows,        /* n_targets x M x 4 */
                             __global const int *offsets,        /* n_targets x M */
                             __global const float *target_depth, /* n_targets x M, metres */
                             __global const int *tables,
                             const int n_hypotheses, const int n_cameras, const int n_targets,
                             const int n_owners, const int cells_x, const int cells_y,
                             const int downscale,
                             __global int *out)                  /* 3 x P x M */
{
    const int gid = get_global_id(0);
    if (gid >= n_hypotheses * n_cameras)
        return;
    const int p = gid / n_cameras, m = gid - p * n_cameras;
    const int ds = downscale;
    const int x0 = min(regions[4 * gid] / ds, cells_x), y0 = min(regions[4 * gid + 1] / ds, cells_y);
    const int x1 = min((regions[4 * gid + 2] + ds - 1) / ds, cells_x);
    const int y1 = min((regions[4 * gid + 3] + ds - 1) / ds, cells_y);
    const int area = max(x1 - x0, 0) * max(y1 - y0, 0);
    const int a = owner[p];
    int total = 0, nearer = 0;
    if (area > 0 && a >= 0 && a < n_owners) {
        const float d = depth[gid];
        for (int t = 0; t < n_targets; ++t) {
            const int w = t * n_cameras + m;
            if (!counted[a * n_targets + t])
                continue;
            const int wx0 = windows[4 * w], wy0 = windows[4 * w + 1];
            const int width = windows[4 * w + 2] - wx0, height = windows[4 * w + 3] - wy0;
            if (width <= 0 || height <= 0)
                continue;
            const int lx0 = clamp(x0 - wx0, 0, width), lx1 = clamp(x1 - wx0, 0, width);
            const int ly0 = clamp(y0 - wy0, 0, height), ly1 = clamp(y1 - wy0, 0, height);
            if (lx0 == lx1 || ly0 == ly1)
                continue;  /* the region misses the window: most targets, for most hypotheses */
            __global const int *table = tables + offsets[w];
            const int stride = width + 1;
            const int shown = table[ly1 * stride + lx1] - table[ly0 * stride + lx1] - table[ly1 * stride + lx0]
                            + table[ly0 * stride + lx0];
            total += shown;
            nearer += target_depth[w] < d ? shown : 0;
        }
    }
    const int n = n_hypotheses * n_cameras;
    out[gid] = total;
    out[n + gid] = nearer;
    out[2 * n + gid] = area;
}
