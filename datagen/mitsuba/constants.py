"""Fixed settings and names of the Mitsuba backend's loaded scenes (`datagen.mitsuba.loaded`).

Plain values shared by the loaded scene and the modules that fill and query it (emitters, the merged
mesh, surface attributes, the ray caster), here so none of them imports `loaded` for a constant.
Lengths in metres.
"""

from __future__ import annotations

import numpy as np

TEXTURE_RES = 64  # texels per side of every slot's base-colour bitmap
PARK_POINT = np.array([0.0, 0.0, -1.0e4])  # where unused slots wait (metres, world)
PARK_SIZE = 1.0e-3  # metres
MIN_ROUGHNESS = 0.02  # principled GGX with alpha ~ 0 is a near-delta lobe: noisy and slow to converge
MAX_DEPTH = 6  # path length (bounces) of the path tracer
# Russian roulette from this path depth on (Mitsuba's default: 5). Unbiased: after the first bounce a path
# survives with probability ~ its throughput, so dark interreflections end early. Measured at 640x480, spp 4,
# 2 idle cores, min of 6 frames, total ms per frame at rr_depth 5 / 3 / 2: street 1098 / 937 / 792, indoor_room
# 999 / 942 / 808, warehouse_black 487 / 452 / 424; PSNR of the denoised frame against a 256-spp reference drops
# by ~1-1.7 dB from 5 to 2 (street 33.0 -> 31.3 dB). docs/mitsuba.md sec. 12.
RR_DEPTH = 2
# Analytic shapes are committed (`LoadedScene._commit_children`) in groups of this many: one update traces every
# changed shape's derived quantities (inverse transform, bounds) into ONE kernel, whose LLVM compile time grows
# faster than linearly with its size (measured: 6,372 operations, 2.3 s, for 30 cylinders; ~37 s for a new
# street structure with ~130 cylinders and ~40 spheres, cold kernel cache). Equal-sized groups of one
# kind trace identical kernels, so one compile serves every group.
UPDATE_CHUNK = 8

MESH_KINDS = ("box", "rectangle", "mesh")
SLOT_KINDS = ("mesh", "sphere", "cylinder")
# per-shape query class: miss, scene object, look through, the merged mesh (ids per face)
CLS_NONE, CLS_OBJECT, CLS_PASS, CLS_MERGED = 0, 1, 2, 3
MERGED = "merged"  # name of the merged mesh (untextured boxes, rectangles and meshes of the scene)

