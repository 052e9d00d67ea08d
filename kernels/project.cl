/* Batched projection of target boxes (thesis §3.5.4, Eq. 3.4-3.5): for every hypothesis p and camera m
 * the 8 corners of the axis-aligned box [x +- w/2] x [y +- d/2] x [z, z + h] are projected with the
 * full OpenCV camera model; the region is the bounding rectangle of the projected corners.
 *
 * Region rounding: pixel i covers [i - 0.5, i + 0.5) (OpenCV's pixel centres are integers), so the
 * region holds every pixel that contains an extreme corner: x0 = floor(umin + 0.5),
 * x1 = floor(umax + 0.5) + 1, then clipped to [0, width]; likewise in y.
 * A box with any corner nearer than MHT_NEAR_M to the image plane gets MHT_REGION_BEHIND and an empty
 * region: its projection is unbounded and the polynomial distortion folds such points back into the
 * image, so no rectangle of it would mean anything. A clipped rectangle with no pixel gets
 * MHT_REGION_OUTSIDE. Flagged boxes have the region (0, 0, 0, 0).
 *
 * The distance (for far-to-near ordering) is from the camera centre to the box centre (x, y, z + h/2).
 * motion_px is the image displacement of the box centre over one frame, from (x, y, z + h/2) to that
 * point + velocity * dt; (0, 0) where either end is behind the camera (no reference direction).
 */
#include "mhtrack.h"

/* One work-item per (box, camera). The body is scalar and free of library calls (see mht_box_region),
 * so that PoCL vectorises it across work-items. */
__kernel void project_boxes(__global const float *positions,   /* P x 3, metres */
                            __global const float *velocities,  /* P x 3, m/s */
                            __global const float *cameras,     /* M x MHT_CAMERA_FLOATS */
                            const int n_boxes, const int n_cameras,
                            const float half_width, const float half_depth, const float height,
                            const float dt,
                            __global int *regions,             /* P x M x 4: x0, y0, x1, y1 */
                            __global int *flags,               /* P x M */
                            __global float *distance,          /* P x M, metres */
                            __global float *motion_px)         /* P x M x 2, pixels per frame */
{
    const int gid = get_global_id(0);
    if (gid >= n_boxes * n_cameras)
        return;
    const int p = gid / n_cameras;
    const int m = gid - p * n_cameras;
    __global const float *cam = cameras + m * MHT_CAMERA_FLOATS;
    const float X = positions[3 * p], Y = positions[3 * p + 1], Z = positions[3 * p + 2];

    int x0, y0, x1, y1;
    const int flag = mht_box_region(cam, X, Y, Z, half_width, half_depth, height, &x0, &y0, &x1, &y1);
    regions[4 * gid] = x0;
    regions[4 * gid + 1] = y0;
    regions[4 * gid + 2] = x1;
    regions[4 * gid + 3] = y1;
    flags[gid] = flag;

    const float Zc = Z + 0.5f * height;
    float u0, v0, z0, u1, v1, z1;
    mht_project_scalar(cam, X, Y, Zc, MHT_NEAR_M, &u0, &v0, &z0);
    mht_project_scalar(cam, X + velocities[3 * p] * dt, Y + velocities[3 * p + 1] * dt,
                       Zc + velocities[3 * p + 2] * dt, MHT_NEAR_M, &u1, &v1, &z1);
    const float xc = cam[0] * X + cam[1] * Y + cam[2] * Zc + cam[9];
    const float yc = cam[3] * X + cam[4] * Y + cam[5] * Zc + cam[10];
    distance[gid] = sqrt(xc * xc + yc * yc + z0 * z0);
    const float du = u1 - u0, dv = v1 - v0;
    const int ok = z0 >= MHT_NEAR_M && z1 >= MHT_NEAR_M && mht_finite(du) && mht_finite(dv);
    motion_px[2 * gid] = ok ? du : 0.0f;
    motion_px[2 * gid + 1] = ok ? dv : 0.0f;
}

/* Bounding rectangles of small boxes for the integral images (the head boxes of the tracker's head
 * term; mhtrack.tracking.detection.box_rectangles is the CPU reference): one work-item per (box,
 * camera). The box stands on (x, y, z + z_offset). Its rectangle is floor(umin), floor(vmin) to
 * ceil(umax), ceil(vmax) of the 8 projected corners (every pixel the projection touches), clipped
 * to the image, and (0, 0, 0, 0) when a corner is nearer than MHT_NEAR_M to the image plane or does
 * not project; written camera-major (M x P x 4, as occupancy.cl's rect_occupancy reads them).
 * in_view (M x P): every corner in front of the camera and inside the image. */
__kernel void project_box_bounds(__global const float *positions,   /* P x 3, metres */
                                 __global const float *cameras,     /* M x MHT_CAMERA_FLOATS */
                                 const int n_boxes, const int n_cameras,
                                 const float half_width, const float half_depth, const float height,
                                 const float z_offset,
                                 __global int *rects,               /* M x P x 4 */
                                 __global uchar *in_view)           /* M x P */
{
    const int gid = get_global_id(0);
    if (gid >= n_boxes * n_cameras)
        return;
    const int p = gid / n_cameras;
    const int m = gid - p * n_cameras;
    __global const float *cam = cameras + m * MHT_CAMERA_FLOATS;
    const float X = positions[3 * p], Y = positions[3 * p + 1], Z = positions[3 * p + 2] + z_offset;
    const float w = cam[28], h = cam[29];
    float umin, vmin, umax, vmax;
    int behind, outside;
    mht_box_corners(cam, X, Y, Z, half_width, half_depth, height, &umin, &vmin, &umax, &vmax, &behind, &outside);
    const int out = m * n_boxes + p;
    rects[4 * out] = behind ? 0 : mht_floor_clamped(umin, 0.0f, w);
    rects[4 * out + 1] = behind ? 0 : mht_floor_clamped(vmin, 0.0f, h);
    rects[4 * out + 2] = behind ? 0 : -mht_floor_clamped(-umax, -w, 0.0f);
    rects[4 * out + 3] = behind ? 0 : -mht_floor_clamped(-vmax, -h, 0.0f);
    in_view[out] = !behind && !outside;
}
