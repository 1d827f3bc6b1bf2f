scene: elliptical_drop2d
