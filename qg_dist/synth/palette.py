"""Named colours and names used in instance texts. A name in a text always matches the rendered colour."""

from __future__ import annotations

COLORS: dict[str, tuple[float, float, float]] = {
    "red": (0.78, 0.08, 0.07),
    "dark red": (0.45, 0.05, 0.05),
    "orange": (0.93, 0.45, 0.08),
    "yellow": (0.95, 0.82, 0.1),
    "lime green": (0.55, 0.85, 0.15),
    "green": (0.1, 0.55, 0.18),
    "dark green": (0.07, 0.3, 0.12),
    "teal": (0.05, 0.5, 0.5),
    "light blue": (0.45, 0.7, 0.93),
    "blue": (0.1, 0.25, 0.8),
    "navy": (0.06, 0.09, 0.35),
    "purple": (0.45, 0.15, 0.6),
    "pink": (0.95, 0.5, 0.68),
    "magenta": (0.85, 0.1, 0.6),
    "white": (0.92, 0.92, 0.9),
    "silver": (0.72, 0.73, 0.75),
    "grey": (0.45, 0.46, 0.47),
    "dark grey": (0.22, 0.22, 0.23),
    "black": (0.05, 0.05, 0.06),
    "brown": (0.42, 0.26, 0.13),
    "beige": (0.85, 0.77, 0.6),
    "cream": (0.95, 0.9, 0.75),
    "tan": (0.78, 0.62, 0.42),
    "brick red": (0.62, 0.26, 0.18),
    "sand": (0.82, 0.72, 0.52),
    "gold": (0.83, 0.66, 0.2),
    "bronze": (0.55, 0.38, 0.18),
    "terracotta": (0.75, 0.38, 0.22),
    "turquoise": (0.2, 0.78, 0.75),
    "olive": (0.45, 0.45, 0.12),
}

BUILDING_COLORS = ["white", "beige", "grey", "brick red", "cream", "sand", "light blue", "blue", "teal",
                   "dark grey", "tan", "pink", "yellow", "orange", "green", "navy", "brown", "purple"]
TOWER_COLORS = ["light blue", "silver", "dark grey", "navy", "teal", "blue", "white", "black", "gold"]
CAR_COLORS = ["red", "blue", "white", "black", "silver", "yellow", "green", "orange", "purple", "light blue",
              "dark red", "pink", "lime green", "brown", "teal", "magenta"]
LAMP_COLORS = ["black", "dark green", "grey", "white", "navy", "bronze"]
BENCH_COLORS = ["brown", "green", "red", "blue", "black", "white", "orange", "tan"]
KIOSK_COLORS = ["red", "yellow", "green", "blue", "orange", "white", "purple", "pink", "teal"]
TOY_COLORS = ["red", "blue", "yellow", "green", "orange", "purple", "pink", "white", "black", "teal",
              "lime green", "magenta", "turquoise", "brown", "light blue", "navy", "gold", "silver"]

AVENUE_NAMES = ["Oak", "Maple", "Elm", "Pine", "Cedar", "Birch", "Willow", "Ash", "Cherry", "Walnut", "Chestnut",
                "Spruce", "Poplar", "Magnolia", "Juniper", "Hawthorn", "Linden", "Sycamore", "Alder", "Cypress",
                "Hazel", "Laurel", "Rowan", "Acacia", "Holly", "Olive", "Palm", "Redwood", "Sequoia", "Yew",
                "Aspen", "Beech", "Cottonwood", "Dogwood", "Fir", "Hemlock", "Hickory", "Larch", "Mulberry",
                "Tamarack"]


def rgb(name: str) -> tuple[float, float, float]:
    return COLORS[name]


def avenue_name(i: int) -> str:
    if i < len(AVENUE_NAMES):
        return f"{AVENUE_NAMES[i]} Avenue"
    return f"{AVENUE_NAMES[i % len(AVENUE_NAMES)]} Avenue {i // len(AVENUE_NAMES) + 1}"

STREET_NAMES = ["Main", "High", "Market", "Church", "Station", "Mill", "Bridge", "King", "Queen", "Park", "Water",
                "Castle", "Harbour", "Union", "Garden"]
AWNING_COLORS = ["red", "green", "blue", "orange", "yellow", "white", "purple", "teal"]
BOLLARD_COLORS = ["black", "grey", "dark green", "yellow"]
