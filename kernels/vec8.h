/* 8 consecutive elements loaded and stored by scalar accesses, which the compiler merges into
 * vector moves: PoCL compiles vload8/vstore8 as calls, and does not vectorise across work-items
 * that each walk a loop, so the kernels that walk lines do 8 elements at a time with these (on
 * GPUs they are plain wide accesses). OpenCL 1.2 C. */
#ifndef MHTRACK_VEC8_H
#define MHTRACK_VEC8_H

#define MHT_LOAD8(T, p) ((T)((p)[0], (p)[1], (p)[2], (p)[3], (p)[4], (p)[5], (p)[6], (p)[7]))
#define MHT_STORE8(p, v)                                                          \
    do {                                                                          \
        (p)[0] = (v).s0; (p)[1] = (v).s1; (p)[2] = (v).s2; (p)[3] = (v).s3;     \
        (p)[4] = (v).s4; (p)[5] = (v).s5; (p)[6] = (v).s6; (p)[7] = (v).s7;     \
    } while (0)

#endif
