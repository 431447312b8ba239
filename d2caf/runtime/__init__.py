"""The imperative shell: transports on real sockets, and (later) the asyncio runtime.

Only this package, :mod:`d2caf.rpc` and :mod:`d2caf.topside` may touch sockets or the wall clock.
"""
