"""pipeline — files, MCAP I/O, ingest, processing runs, batch, dataframes, Rerun and the CLI.

Public API (documented in the README):

- :func:`pipeline.tables.frames.read_frames` / :func:`pipeline.tables.frames.read_frame` —
  recordings as polars DataFrames.
- :func:`pipeline.processing.process.process_recording` — run strapdown + filters on a recording.

Importing it changes nothing outside it; the ``insgps`` processes tune numba, the allocator,
the BLAS threads and the garbage collector themselves (:mod:`pipeline.runtime`).
"""

__all__ = ["read_frames", "read_frame"]


def __getattr__(name):  # lazy: keep `import pipeline` cheap
    if name in ("read_frames", "read_frame"):
        from pipeline.tables import frames

        return getattr(frames, name)
    raise AttributeError(name)
