"""Many recordings at once: the worker pool, its fork server and the modules the server preloads."""
