"""Taichi kernels: pure functions of the fields passed in, no Python-side state.

Each kernel takes a `tiheap.state.State` as a template argument (its fields are
resolved at compile time) and plain scalars, so one compiled kernel serves
every run with the same lattice size.
"""
