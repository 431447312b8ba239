"""Software-in-the-loop simulation: vehicle stubs, MCM world, acoustic channel."""
