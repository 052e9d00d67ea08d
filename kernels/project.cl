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
    const float3 X = vload3(p, positions);

    float umin = INFINITY, umax = -INFINITY, vmin = INFINITY, vmax = -INFINITY;
    int behind = 0;
    for (int j = 0; j < 8; ++j) {
        const float3 corner = X + (float3)((j & 1) ? half_width : -half_width,
                                           (j & 2) ? half_depth : -half_depth,
                                           (j & 4) ? height : 0.0f);
        float3 Xc = mht_world_to_camera(cam, corner);
        behind |= !(Xc.z >= MHT_NEAR_M);
        Xc.z = fmax(Xc.z, MHT_NEAR_M);  /* keeps the division finite; the result is unused if behind */
        const float2 uv = mht_camera_to_pixel(cam, Xc);
        umin = fmin(umin, uv.x);
        umax = fmax(umax, uv.x);
        vmin = fmin(vmin, uv.y);
        vmax = fmax(vmax, uv.y);
    }
    /* A rational distortion model can divide by ~0 far outside the field of view. */
    behind |= !(isfinite(umin) && isfinite(umax) && isfinite(vmin) && isfinite(vmax));

    const float w = (float)mht_camera_width(cam), h = (float)mht_camera_height(cam);
    /* Clamp in float before converting: huge coordinates must not overflow the int conversion. */
    const int x0 = (int)clamp(floor(umin + 0.5f), 0.0f, w);
    const int x1 = (int)clamp(floor(umax + 0.5f) + 1.0f, 0.0f, w);
    const int y0 = (int)clamp(floor(vmin + 0.5f), 0.0f, h);
    const int y1 = (int)clamp(floor(vmax + 0.5f) + 1.0f, 0.0f, h);
    int flag = behind ? MHT_REGION_BEHIND : 0;
    if (!behind && (x0 >= x1 || y0 >= y1))
        flag = MHT_REGION_OUTSIDE;
    const int4 region = flag ? (int4)(0, 0, 0, 0) : (int4)(x0, y0, x1, y1);
    vstore4(region, gid, regions);
    flags[gid] = flag;

    const float3 centre = X + (float3)(0.0f, 0.0f, 0.5f * height);
    const float3 c0 = mht_world_to_camera(cam, centre);
    const float3 c1 = mht_world_to_camera(cam, centre + vload3(p, velocities) * dt);
    distance[gid] = length(c0);
    float2 motion = (float2)(0.0f, 0.0f);
    if (c0.z >= MHT_NEAR_M && c1.z >= MHT_NEAR_M) {
        motion = mht_camera_to_pixel(cam, c1) - mht_camera_to_pixel(cam, c0);
        if (!(isfinite(motion.x) && isfinite(motion.y)))
            motion = (float2)(0.0f, 0.0f);
    }
    vstore2(motion, gid, motion_px);
}
