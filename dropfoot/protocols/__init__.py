"""The device protocols, both ends: the orthosis I/O board's frames and ScienceMode2's framing.

Shared by the device runtime (:mod:`dropfoot.runtime`, the host side) and the emulators
(:mod:`dropfoot.devicesim`, the device side), which are independent of each other.
"""
