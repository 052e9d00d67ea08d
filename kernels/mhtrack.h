/* Shared helpers of the mhtrack kernels: the packed camera model and its projection.
 *
 * A camera is MHT_CAMERA_FLOATS consecutive floats (written by mhtrack.camera.Camera.packed()):
 *   [0..8]   R, row-major (world -> camera rotation)
 *   [9..11]  t (world -> camera translation, metres)
 *   [12..15] fx, fy, cx, cy (pixels)
 *   [16..27] k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 (OpenCV's distortion, unused ones are 0)
 *   [28..29] image width, height (pixels)
 *   [30..31] padding
 * OpenCL 1.2 C, float32 only.
 */
#ifndef MHTRACK_H
#define MHTRACK_H

#define MHT_CAMERA_FLOATS 32

/* Point in the camera frame: Xc = R X + t. */
inline float3 mht_world_to_camera(__global const float *cam, float3 X)
{
    return (float3)(cam[0] * X.x + cam[1] * X.y + cam[2] * X.z + cam[9],
                    cam[3] * X.x + cam[4] * X.y + cam[5] * X.z + cam[10],
                    cam[6] * X.x + cam[7] * X.y + cam[8] * X.z + cam[11]);
}

/* OpenCV's distortion model (as cv2.projectPoints) on normalised coordinates (x, y) = (Xc/Zc,
 * Yc/Zc): the pixel (u, v). Scalars only, so that the kernels that call it stay vectorisable by
 * PoCL's work-item loops; clang inlines it. */
inline void mht_distort(__global const float *cam, float x, float y, float *u, float *v)
{
    const float r2 = x * x + y * y, r4 = r2 * r2, r6 = r4 * r2;
    const float radial = (1.0f + cam[16] * r2 + cam[17] * r4 + cam[20] * r6)
                       / (1.0f + cam[21] * r2 + cam[22] * r4 + cam[23] * r6);
    const float xd = x * radial + 2.0f * cam[18] * x * y + cam[19] * (r2 + 2.0f * x * x)
                   + cam[24] * r2 + cam[25] * r4;
    const float yd = y * radial + cam[18] * (r2 + 2.0f * y * y) + 2.0f * cam[19] * x * y
                   + cam[26] * r2 + cam[27] * r4;
    *u = cam[12] * xd + cam[14];
    *v = cam[13] * yd + cam[15];
}

/* Pixel of a point in the camera frame (as cv2.projectPoints).
 * The caller checks Xc.z > 0: points on or behind the image plane have no meaningful pixel. */
inline float2 mht_camera_to_pixel(__global const float *cam, float3 Xc)
{
    const float inv_z = 1.0f / Xc.z;
    float u, v;
    mht_distort(cam, Xc.x * inv_z, Xc.y * inv_z, &u, &v);
    return (float2)(u, v);
}

/* The same model on scalars: world point (X, Y, Z) -> depth z_cam and, if z_cam > 0, its pixel.
 * Written without vector types, which keep LLVM's loop vectoriser (PoCL's work-item loops) from
 * vectorising a kernel across work-items. Depths below z_min are clamped to it for the division. */
inline void mht_project_scalar(__global const float *cam, float X, float Y, float Z, float z_min,
                               float *u, float *v, float *z_cam)
{
    const float xc = cam[0] * X + cam[1] * Y + cam[2] * Z + cam[9];
    const float yc = cam[3] * X + cam[4] * Y + cam[5] * Z + cam[10];
    const float zc = cam[6] * X + cam[7] * Y + cam[8] * Z + cam[11];
    *z_cam = zc;
    const float inv_z = 1.0f / (zc > z_min ? zc : z_min);
    mht_distort(cam, xc * inv_z, yc * inv_z, u, v);
}

inline int mht_camera_width(__global const float *cam) { return (int)cam[28]; }
inline int mht_camera_height(__global const float *cam) { return (int)cam[29]; }

/* Euclidean distance from the camera centre to a world point: |R X + t| (R is orthonormal). */
inline float mht_camera_distance(__global const float *cam, float3 X)
{
    return length(mht_world_to_camera(cam, X));
}

/* Projected target boxes (kernels/project.cl), read by the likelihood and occlusion kernels.
 * A region is the integer pixel rectangle [x0, x1) x [y0, y1), clipped to the image. */
#define MHT_NEAR_M 0.01f          /* a box corner nearer than this to the image plane is "behind" */
#define MHT_REGION_BEHIND 1       /* some corner behind the camera: no region */
#define MHT_REGION_OUTSIDE 2      /* the projected rectangle misses the image: no region */

/* Scalar helpers without library calls: a call (fmin, floor, ...) or a vector type in a kernel's
 * body keeps PoCL from vectorising its work-item loop (measured 4x slower in project.cl). */
inline float mht_min(float a, float b) { return a < b ? a : b; }
inline float mht_max(float a, float b) { return a > b ? a : b; }
inline int mht_finite(float a) { return a - a == 0.0f; }  /* false for inf and NaN */
/* floor(x) clamped to [lo, hi] (clamped first, so that huge values cannot overflow the conversion) */
inline int mht_floor_clamped(float x, float lo, float hi)
{
    const float c = x < lo ? lo : (x > hi ? hi : x);
    const int i = (int)c;
    return i - ((float)i > c);
}

/* The 8 projected corners of the box [X +- half_width] x [Y +- half_depth] x [Z, Z + height] in a
 * camera: their bounding box in pixels, whether a corner is nearer than MHT_NEAR_M to the image
 * plane or does not project (behind: 1), and whether a corner falls outside the image (outside: 1). */
inline void mht_box_corners(__global const float *cam, float X, float Y, float Z, float half_width,
                            float half_depth, float height, float *umin, float *vmin, float *umax,
                            float *vmax, int *behind, int *outside)
{
    const float w = cam[28], h = cam[29];
    float u0 = INFINITY, u1 = -INFINITY, v0 = INFINITY, v1 = -INFINITY;
    int back = 0, out = 0;
#pragma unroll
    for (int j = 0; j < 8; ++j) {
        float u, v, zc;
        mht_project_scalar(cam, X + ((j & 1) ? half_width : -half_width),
                           Y + ((j & 2) ? half_depth : -half_depth), Z + ((j & 4) ? height : 0.0f),
                           MHT_NEAR_M, &u, &v, &zc);
        back |= !(zc >= MHT_NEAR_M);
        out |= (u < 0.0f) | (u >= w) | (v < 0.0f) | (v >= h);  /* no branch: PoCL vectorises */
        u0 = mht_min(u0, u);
        u1 = mht_max(u1, u);
        v0 = mht_min(v0, v);
        v1 = mht_max(v1, v);
    }
    /* A rational distortion model can divide by ~0 far outside the field of view. */
    back |= !(mht_finite(u0) && mht_finite(u1) && mht_finite(v0) && mht_finite(v1));
    *umin = u0;
    *vmin = v0;
    *umax = u1;
    *vmax = v1;
    *behind = back;
    *outside = out;
}

/* The region of the box [X +- half_width] x [Y +- half_depth] x [Z, Z + height] in a camera: the
 * pixels [x0, x1) x [y0, y1) holding its 8 projected corners' bounding rectangle (pixel i covers
 * [i - 0.5, i + 0.5)), clipped to the image. Returns 0, MHT_REGION_BEHIND (some corner nearer than
 * MHT_NEAR_M to the image plane, or a corner that does not project) or MHT_REGION_OUTSIDE; the
 * region is (0, 0, 0, 0) when flagged. */
inline int mht_box_region(__global const float *cam, float X, float Y, float Z, float half_width,
                          float half_depth, float height, int *x0, int *y0, int *x1, int *y1)
{
    float umin, vmin, umax, vmax;
    int behind, outside;
    mht_box_corners(cam, X, Y, Z, half_width, half_depth, height, &umin, &vmin, &umax, &vmax, &behind, &outside);
    const float w = cam[28], h = cam[29];
    const int rx0 = mht_floor_clamped(umin + 0.5f, 0.0f, w);
    const int rx1 = mht_floor_clamped(umax + 0.5f, -1.0f, w - 1.0f) + 1;
    const int ry0 = mht_floor_clamped(vmin + 0.5f, 0.0f, h);
    const int ry1 = mht_floor_clamped(vmax + 0.5f, -1.0f, h - 1.0f) + 1;
    const int flag = behind ? MHT_REGION_BEHIND : ((rx0 >= rx1 || ry0 >= ry1) ? MHT_REGION_OUTSIDE : 0);
    *x0 = flag ? 0 : rx0;
    *y0 = flag ? 0 : ry0;
    *x1 = flag ? 0 : rx1;
    *y1 = flag ? 0 : ry1;
    return flag;
}

#endif
