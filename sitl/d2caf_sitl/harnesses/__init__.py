"""Conformance-kit harnesses for the SITL stubs: one per adapter (see d2caf_adapters.conformance)."""
