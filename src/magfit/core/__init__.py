"""Core: the result type, recordings, errors, atomic files and the numeric kernels.

Everything else in magfit builds on this layer; it imports nothing from the others.
"""
