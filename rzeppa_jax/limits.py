"""Engineering limits results are checked against (no dependencies: the report reads them)."""

# ISO 76's static load rating: a ball contact at 4,200 MPa takes a permanent deformation of
# 1e-4 of the ball diameter (the limit ball-bearing practice designs to)
STATIC_PRESSURE_LIMIT_MPA = 4200.0
# the kinds of contact a model reports pressures for, in words
CONTACT_NAMES = {"groove": "ball-groove", "inner_flank": "inner-ring flank",
                 "outer_flank": "outer-ring flank", "cage_window": "cage window"}
