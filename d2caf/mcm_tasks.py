"""The mine countermeasures (MCM) task dictionary, the first ``d2caf.tasks`` plugin (paper IV.A).

A survey vehicle (long-range SAS) sweeps an area and creates a ``reacquire`` task per contact;
a reacquisition vehicle (short-range sonar or camera) inspects the contact and classifies it: a
mine-like contact spawns ``identify``; a contact identified as a mine spawns ``neutralize`` when
some vehicle of the squad can neutralize. The contact id travels as the parameter of the
point tasks, so the chain reacquire -> identify -> neutralize stays attached to its contact.

A ``clearance`` of an area is a composite task (:mod:`d2caf.tasks.decomposition`): it decomposes
into one ``survey`` box per survey vehicle, with whole lanes in proportion to the vehicles'
cruise speeds (so they finish together), and adopts the reacquire, identify and neutralize tasks
that its contacts spawn inside its area. No vehicle does a clearance itself.

``reacquire`` and ``identify`` are concurrent: a reacquisition vehicle that can identify may hold
an identify beside the reacquire it runs, and its plan ends with the identify's hold (no second
trip out to the contact later, and no teammate sent for it).

==========  ========  ==============  ==========  ====================  ==================================
type        code      capability bit  geometry    parameter             spawns on success
==========  ========  ==============  ==========  ====================  ==================================
survey      0         0               area        lane spacing, m       reacquire, per ``contact``
reacquire   1         1               point       contact id            identify, if ``mine_like``
identify    2         2               point       contact id            neutralize, if ``mine`` and capable
neutralize  3         3               point       contact id            nothing
clearance   4         4               area        lane spacing, m       (composite: survey boxes, adopts
                                                                        reacquire, identify, neutralize)
==========  ========  ==============  ==========  ====================  ==================================
"""

from __future__ import annotations

from d2caf.tasks import Geometry, Spawn, TaskDictionary, TaskType
from d2caf.tasks.decomposition import AreaSplit

__all__ = ["CONTACT", "MCM_TASKS", "MINE", "MINE_LIKE"]

CONTACT = "contact"
"""Outcome of a survey (reported once per contact found): spawns a reacquire."""
MINE_LIKE = "mine_like"
"""Outcome of a reacquire whose contact was classified mine-like: spawns an identify."""
MINE = "mine"
"""Outcome of an identify that confirmed a mine: spawns a neutralize (if a vehicle can)."""

MCM_TASKS = TaskDictionary(
    "mcm",
    [
        TaskType(
            "survey",
            code=0,
            capability_bit=0,
            geometry=Geometry.AREA,
            parameter="lane spacing",
            parameter_unit="m",
            spawns=(Spawn("reacquire", when=CONTACT),),
            description="sweep an area in straight lawnmower legs with a long-range sonar",
        ),
        TaskType(
            "reacquire",
            code=1,
            capability_bit=1,
            geometry=Geometry.POINT,
            parameter="contact id",
            spawns=(Spawn("identify", when=MINE_LIKE),),
            description="go to a contact, inspect it with a short-range sensor, classify it",
            concurrent=frozenset({"identify"}),
        ),
        TaskType(
            "identify",
            code=2,
            capability_bit=2,
            geometry=Geometry.POINT,
            parameter="contact id",
            spawns=(Spawn("neutralize", when=MINE, needs_capable_vehicle=True),),
            description="identify a mine-like contact (optical or acoustic camera)",
            concurrent=frozenset({"reacquire"}),
        ),
        TaskType(
            "neutralize",
            code=3,
            capability_bit=3,
            geometry=Geometry.POINT,
            parameter="contact id",
            description="neutralize an identified mine",
        ),
        TaskType(
            "clearance",
            code=4,
            capability_bit=4,
            geometry=Geometry.AREA,
            parameter="lane spacing",
            parameter_unit="m",
            description="clear an area of mines: survey boxes, then each contact's follow-ups",
            decomposition=AreaSplit(
                child_type="survey",
                adopts=frozenset({"reacquire", "identify", "neutralize"}),
            ),
        ),
    ],
    description="naval mine countermeasures: survey, reacquire, identify, neutralize, clearance",
)
"""The MCM task dictionary (plugin key ``mcm`` of the ``tasks`` group)."""
