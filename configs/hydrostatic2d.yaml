scene: hydrostatic2d
