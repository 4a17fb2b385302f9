"""World geometry shared by the scene builder (`sim.scene`) and camera validation (`cameras`): one source.

World frame: metres, z up, the table top is the plane z = 0, the robot base (panda_link0) stands at the
origin facing +x. This module sits at the bottom of the package (numpy only) because `cameras` validates
poses against the table, floor and robot base without importing the simulator.
"""

from __future__ import annotations

TABLE_EXTENT = (-0.3, 1.0, -0.7, 0.7)  # table top footprint: x_min, x_max, y_min, y_max (m)
TABLE_TOP_Z = 0.0
TABLE_THICKNESS = 0.05  # visual slab under the collision plane
FLOOR_Z = -0.77  # the floor plane (visual only); the table's legs reach down to it
ROOM_HALF_SIZE = 3.0  # walls of a 6 m x 6 m room (visual only)
WALL_HEIGHT = 3.0
WORKSPACE_CENTER = (0.5, 0.0, 0.0)  # what every external camera must see
BASE_RADIUS = 0.12  # robot base (panda_link0) approximated as a cylinder around the z axis ...
BASE_HEIGHT = 0.35  # ... from z = 0 to z = BASE_HEIGHT
