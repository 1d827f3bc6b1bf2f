scene: extrude3d
