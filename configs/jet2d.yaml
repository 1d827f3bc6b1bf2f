# Cheap 2D liquid jet (paper sec. 4.3 in a plane): a 0.5 mm water sheet at 20 m/s from a nozzle
# (inflow into preallocated slots) into still air on a jax-cfd staggered grid (every side an open
# pressure outflow: docs/two_phase.md).  Probes: penetration, n_droplets, gas_speed_max,
# momentum_liquid, momentum_gas.  Run by the driver with the coupled system (mpsjax.coupling.coupled_system).
scene: jet2d
scheme: MPS-HS-HL-ECS-GC-BK-AC
effects: [viscosity, surface_tension, walls, gas, inflow]
particles:
  spacing: 5.0e-5
fluid:
  density: 1000.0
  viscosity: 1.0e-6
  surface_tension: 0.0728
gravity: [0.0, 0.0]
time:
  t_end: 5.0e-5
  dt_max: 5.0e-7
  chunk: 20
output:
  interval: 1.0e-5
geometry:
  width: 5.0e-4
  velocity: 20.0
  channel_length: 2.0e-4
  box_length: 3.0e-3
  box_height: 2.0e-3
gas:                         # the Euler-grid air (docs/two_phase.md)
  density: 1.2
  viscosity: 1.5e-5
  cells_per_mm: 16
  boundaries: [outflow, outflow]   # open pressure outflow on every side (no sponge)
