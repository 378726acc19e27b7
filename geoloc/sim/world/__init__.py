"""The World: a town made queryable at one epoch (ray casting, ground colour and height).

A :class:`World` is built from a :class:`~geoloc.sim.town.Town` for an *epoch*: ``"drive"`` (when the vehicle
drives) or ``"aerial"`` (when the orthophoto was flown). The two epochs share the town's static layout and
differ in everything a real orthophoto taken years apart differs in: which parking slots are taken and by which
cars, where the moving cars are, the season (grass, crops, tree canopies; bare deciduous trees in early spring),
faded or repainted markings, asphalt tone, and the sun (``sun_dir_world``). See docs/simulator_world.md.

Representation (built for about 1.5 million rays per second on 2 cores; kernels in :mod:`geoloc.sim.raycast`):

- ground: a raster of surface classes (default 0.1 m cells) covering the town and a margin; each class has a
  height (0, or 0.15 m for sidewalks and curbs, so curb faces are vertical steps), a colour per epoch modulated
  by procedural noise, a :class:`Material` and a lidar reflectance. Outside the raster: grass at z = 0.
- objects: analytic primitives (convex polytopes for buildings with flat or gabled roofs, hedges and vehicles;
  vertical cylinders for trunks; ellipsoids for canopies) in a uniform 2-D grid (default 4 m cells);
- moving vehicles: boxes placed along their lane paths at the query time ``t_s``.

Frames: everything is in the ``world`` frame (metres, x east, y north, z up, ground at z = 0).

Modules:

- :mod:`~geoloc.sim.world.surfaces`: :class:`Material`, :data:`REFLECTANCE`, the ground classes' materials, texture
  and height (:data:`CURB_HEIGHT_M`), the season palettes;
- :mod:`~geoloc.sim.world.vehicles`: parked (:class:`Vehicles`) and moving (:class:`MovingVehicles`) cars;
- :mod:`~geoloc.sim.world.primitives`: the primitives' arrays for the kernels (boxes, gabled houses, cars) and the
  grids' cell lists;
- :mod:`~geoloc.sim.world.engine`: :class:`World` (built from a town at an epoch; ray casts, ground queries),
  :class:`WorldConfig`, :class:`RayHits`, :data:`EPOCHS`.

:func:`~geoloc.sim.aerial_render.render_aerial_tiles` (the orthophoto of a world) is re-exported here.
"""

from geoloc.sim.aerial_render import render_aerial_tiles
from geoloc.sim.world.engine import EPOCHS, RayHits, World, WorldConfig
from geoloc.sim.world.surfaces import CURB_HEIGHT_M, REFLECTANCE, Material
from geoloc.sim.world.vehicles import MovingVehicles, Vehicles

__all__ = [
    "Material",
    "EPOCHS",
    "RayHits",
    "WorldConfig",
    "Vehicles",
    "MovingVehicles",
    "World",
    "render_aerial_tiles",
    "REFLECTANCE",
    "CURB_HEIGHT_M",
]
