# A population of benches for `backlash-testbench robust --spread config/spread.yaml`: how the plant
# parameters of a product line or a lab's benches spread around config/testbench.yaml (SI units).
#   {uniform: [low, high]}, {normal: [mean, std]}, {list: [a, b, ...]};
#   relative: true -> the numbers are fractions of the nominal value (value = nominal x (1 + x)).
# Only the bench's own values may spread: model.*, friction.*, current_loop_bandwidth, sensor.*.
# The controller, the observer and the compensator keep the nominal model (they are designed once).
model.backlash: {uniform: [0.017453292519943295, 0.04363323129985824]}   # rad: 1 deg .. 2.5 deg
model.K_gear: {uniform: [-0.30, 0.0], relative: true}     # worn gears: up to 30 % softer
model.c_gear: {uniform: [-0.30, 0.30], relative: true}
model.J_load: {uniform: [-0.20, 0.20], relative: true}    # loads +-20 %
model.K_shaft: {normal: [0.0, 0.05], relative: true}      # shafts: 5 % (1 sigma)
