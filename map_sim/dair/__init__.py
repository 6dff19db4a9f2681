"""DAIR-V2X-Seq-SPD: reader, planning targets, replay observations and the sim exporter.

The format is defined in ``shared/spec/openloop-dair-v2x.md``.
"""
