"""pipeline — files, MCAP I/O, ingest, processing runs, batch, dataframes, Rerun and the CLI.

Public API (documented in the README):

- :func:`pipeline.frames.read_frames` / :func:`pipeline.frames.read_frame` —
  recordings as polars DataFrames.
- :func:`pipeline.process.process_recording` — run strapdown + filters on a recording.
"""

import navcore as _navcore  # noqa: F401  (cheap: installs navcore._blas_probe before numba is set up)

__all__ = ["read_frames", "read_frame"]


def __getattr__(name):  # lazy: keep `import pipeline` cheap
    if name in ("read_frames", "read_frame"):
        from . import frames

        return getattr(frames, name)
    raise AttributeError(name)
