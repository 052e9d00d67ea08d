"""CPU references that only the tests use: each is the independent answer a kernel or the
tracker is checked against (MOG2, TV-L1, the tracker's observer over box scenes)."""
