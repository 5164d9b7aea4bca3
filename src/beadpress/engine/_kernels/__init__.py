"""Compiled kernels (numba).  Private: they take arrays and scalars only and report failure by status codes.

Python code outside ``_kernels`` orchestrates; nothing here knows about configs, files or dataclasses.
"""
