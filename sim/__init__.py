"""Emulated HypoSEA boards on MuJoCo plants, served over UDP (see docs/emulator.md)."""
