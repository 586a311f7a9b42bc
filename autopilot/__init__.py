"""The autopilot: depth controllers (no sockets) and the fixed-rate vehicle process around them."""
