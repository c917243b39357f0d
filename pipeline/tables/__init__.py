"""Recordings as tables: polars DataFrames and Parquet export."""
