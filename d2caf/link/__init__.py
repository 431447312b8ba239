"""The link layer, sans-I/O: frames, outgoing queues and the frame builder, link statistics.

Everything here takes bytes, messages and the current time as inputs and returns bytes and
decisions; sockets and clocks live in the shell (``d2caf.runtime``).
"""
