"""Named random streams: the offsets added to a bake's ``seed`` so that each sampling step
draws its own numbers.  The values are fixed (a seed gives the same colors from one
version to the next); a new stream takes a new large prime."""
from __future__ import annotations

# --- The solve ------------------------------------------------------------------------
#: Points on the patches for their direct light (fronts), and those points' light samples.
PATCH_POINTS, PATCH_LIGHT = 7919, 104729
#: Each sun's own light samples on glossy patches (core.gloss), and the one shot of its
#: gloss along their lobes.
PATCH_SUN, PATCH_GLOSS = 104723, 104717
#: The same for the back sides of two-sided patches.
BACK_PATCH_POINTS, BACK_PATCH_LIGHT = 7927, 104743
#: The cosine rays that find which back sides get a patch of their own.
EXPOSED_BACKS = 15731
#: Points on the faces that other geometry cuts, and their rays that find the part of
#: the face buried inside a closed object.
VISIBLE_POINTS, VISIBLE_RAYS = 15737, 15739

# --- The shade stage (corner colors) -----------------------------------------------------
#: Light samples at the shading points.
SHADE_DIRECT = 15485863
#: The sky's samples at the points of smooth vertices that the face planes split (each its own).
SHADE_DIRECT_SKY = 15485879
#: Each sun's own samples at the points, where its gloss goes along the lobe (core.gloss).
SHADE_DIRECT_SUN = 15485933
#: Light samples at the corners on a sharp shadow's edge, at their own points.
SHADE_EDGE_DIRECT = 15485917
#: The emitters' cosine rays (the other half of the MIS pair); plus the corners a point
#: stands for.
SHADE_EMITTER_RAYS = 32452843
#: The few cosine rays that find the corners buried inside closed objects.
SHADE_BURIED = 86028121
#: Points on the faces that may miss their light, and those points' light samples.
SHADE_FACE_POINTS, SHADE_FACE_LIGHT = 86028157, 86028161
#: The new estimate of the direct light at the brightest points (light samples, and
#: added to the emitters' cosine rays' seeds).
SHADE_BRIGHTEST = 15485867
#: The brightest points' corners at Cycles' corner points (light samples; + 1: the cosine rays).
SHADE_HOT_CORNERS = 15485927
#: Light samples at the face centres (what the gather's hits read between the corners).
SHADE_CENTRES = 104395301
#: The final gather; plus the pass (0, 1, ...).
SHADE_GATHER = 49979687
#: The adaptive gather's extra rays: this times the level (1, 2, ...).
GATHER_LEVEL = 1000003
#: The new estimate at the noisiest points (reconstruct._noisiest_again): plus its rays.
GATHER_NOISY = 2000003
#: The rays shot from the bright faces onto the shading points (core.bright).
SHADE_BRIGHT = 179424691
#: Light samples at those rays' origins (the direct light the bright faces reflect).
SHADE_BRIGHT_DIRECT = 179424697
#: The few rays that tell which share of each bright face's rays reach the baked faces.
SHADE_BRIGHT_PILOT = 179424719
#: Light samples at the corners of the back sides (two-sided scenes).
SHADE_BACK_DIRECT = 179424673
#: Next-event estimation at gather hits: the seed + HIT_LIGHT_CHUNK * chunk + 1.
HIT_LIGHT_CHUNK = 7
#: The same for near hits (NearHits): their light samples and their one more bounce.
NEAR_LIGHT, NEAR_BOUNCE = 3, 5
#: ... and their suns' samples, where the gloss goes along the lobe.
NEAR_SUN = 6

# --- Mesh refinement ---------------------------------------------------------------------
#: Scoring the edges after pass k: the seed + REFINE_PASS * (k + 1).
REFINE_PASS = 7919
