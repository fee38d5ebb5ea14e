"""Shared by the packages of the xy-servo-tune graph (see docs/architecture.md)."""
