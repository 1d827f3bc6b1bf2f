scene: hydrostatic3d
