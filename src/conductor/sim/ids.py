"""Id namespaces of the simulator.

Ray hit ids: 0 = no return, 1 = ground, 2..79 = structures (buildings), 80..99 =
street furniture by kind (trees, poles, signs, walls: clutter, not objects),
100..999 = parked vehicles, >= 1000 = moving vehicles. Object ids of the ground truth are the
parked and moving vehicles' hit ids. Agent ids: the RSU is 0, a CAV's agent id is its
vehicle id.
"""

NO_HIT_ID = 0
GROUND_ID = 1
STRUCTURE_ID_BASE = 2
FURNITURE_ID_BASE = 80
PARKED_ID_BASE = 100
FIRST_VEHICLE_ID = 1000
RSU_AGENT_ID = 0
MAX_STRUCTURES = FURNITURE_ID_BASE - STRUCTURE_ID_BASE
MAX_PARKED = FIRST_VEHICLE_ID - PARKED_ID_BASE
