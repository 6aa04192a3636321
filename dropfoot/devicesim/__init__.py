"""Simulated devices (issue 14): a RehaStim2 emulator, the I/O board emulator and the virtual
patient behind them, over pseudo-terminals (``dropfoot device-sim``)."""
