"""Map geometry and intersection derivation shared by the map adapters (Lanelet2, AV2, ...)."""
