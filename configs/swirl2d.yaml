scene: swirl2d
