"""Codec implementations for d2caf: the spec-driven compact engine, CCL, and the message sets."""
