"""One processing run: configuration, inputs read from a recording, the engine run, outputs written back; truth and evaluation."""
