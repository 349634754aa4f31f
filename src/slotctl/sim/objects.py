"""The object catalogue: the coloured primitives and robosuite's household objects a scene can hold."""

from __future__ import annotations

MAX_OBJECTS = 6
OBJECT_SETS = ("primitives", "household")
PRIMITIVES = (  # name, shape, rgba, half-size (box) or (radius, half-height) (cylinder)
    ("red_box", "box", (0.9, 0.1, 0.1, 1), (0.03, 0.03, 0.03)),
    ("green_cylinder", "cylinder", (0.1, 0.8, 0.15, 1), (0.03, 0.03)),
    ("blue_box", "box", (0.1, 0.25, 0.95, 1), (0.036, 0.025, 0.03)),
    ("yellow_cylinder", "cylinder", (0.95, 0.85, 0.1, 1), (0.026, 0.035)),
    ("magenta_box", "box", (0.9, 0.1, 0.85, 1), (0.025, 0.036, 0.03)),
    ("cyan_cylinder", "cylinder", (0.1, 0.85, 0.9, 1), (0.033, 0.026)),
)
HOUSEHOLD = (("can", "CanObject"), ("milk", "MilkObject"), ("cereal", "CerealObject"),  # robosuite.models.objects
             ("bread", "BreadObject"), ("lemon", "LemonObject"), ("bottle", "BottleObject"))


def object_names(object_set: str, n: int) -> list[str]:
    """The first n objects of a set, in scene order (mask id 2 + index)."""
    return [row[0] for row in (PRIMITIVES if object_set == "primitives" else HOUSEHOLD)[:n]]


def make_objects(object_set: str, n: int) -> list:
    """robosuite MujocoObjects for the first n objects of a set."""
    import slotctl.sim._robosuite  # noqa: F401  (robosuite, imported quietly)
    from robosuite.models import objects

    if object_set == "primitives":
        return [(objects.BoxObject if shape == "box" else objects.CylinderObject)(
                    name=name, size=size, rgba=rgba, density=400.0, friction=(0.6, 0.005, 0.0001), solref=(0.01, 1.0))
                for name, shape, rgba, size in PRIMITIVES[:n]]
    return [getattr(objects, cls)(name=name) for name, cls in HOUSEHOLD[:n]]
