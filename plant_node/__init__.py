"""The testbench plant: the simulation model now, the hardware bridge node later."""
