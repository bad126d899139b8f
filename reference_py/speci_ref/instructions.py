"""The 40 LIBERO task instructions in training order (reference_spec.md §8).

These are the texts the model embeds: derived from the BDDL file names as LIBERO's
``grab_language_from_filename`` does (underscores to spaces, LIBERO-10's scene prefix dropped).
The Rust simulator derives the same strings from the BDDL files and checks them against §8.
"""
import os
import re
from pathlib import Path

SUITES: dict[str, list[str]] = {
    "libero_object": [
        f"pick up the {o} and place it in the basket" for o in (
            "alphabet soup", "cream cheese", "salad dressing", "bbq sauce", "ketchup",
            "tomato sauce", "butter", "milk", "chocolate pudding", "orange juice")
    ],
    "libero_goal": [
        "open the middle drawer of the cabinet",
        "put the bowl on the stove",
        "put the wine bottle on top of the cabinet",
        "open the top drawer and put the bowl inside",
        "put the bowl on top of the cabinet",
        "push the plate to the front of the stove",
        "put the cream cheese in the bowl",
        "turn on the stove",
        "put the bowl on the plate",
        "put the wine bottle on the rack",
    ],
    "libero_spatial": [
        f"pick up the black bowl {where} and place it on the plate" for where in (
            "between the plate and the ramekin", "next to the ramekin", "from table center",
            "on the cookie box", "in the top drawer of the wooden cabinet", "on the ramekin",
            "next to the cookie box", "on the stove", "next to the plate", "on the wooden cabinet")
    ],
    "libero_10": [
        "put both the alphabet soup and the tomato sauce in the basket",
        "put both the cream cheese box and the butter in the basket",
        "turn on the stove and put the moka pot on it",
        "put the black bowl in the bottom drawer of the cabinet and close it",
        "put the white mug on the left plate and put the yellow and white mug on the right plate",
        "pick up the book and place it in the back compartment of the caddy",
        "put the white mug on the plate and put the chocolate pudding to the right of the plate",
        "put both the alphabet soup and the cream cheese box in the basket",
        "put both moka pots on the stove",
        "put the yellow and white mug in the microwave and close it",
    ],
}


def all_instructions() -> list[str]:
    return [text for suite in SUITES.values() for text in suite]


LIBERO_DIR = Path(os.environ.get("SPECI_LIBERO_DIR", Path(__file__).resolve().parents[2] / "third_party" / "libero"))


def instruction_from_filename(name: str) -> str:
    """LIBERO's grab_language_from_filename: drop '.bddl' and a leading SCENE prefix, '_' -> ' '."""
    stem = name[:-len(".bddl")] if name.endswith(".bddl") else name
    match = re.match(r"^[A-Z_]*SCENE\d+_(.*)$", stem)
    return (match.group(1) if match else stem).replace("_", " ")


def bddl_languages(libero_dir: Path = LIBERO_DIR) -> dict[str, str]:
    """{model instruction: the BDDL file's (:language ...) text} for the 40 tasks (switch instruction_text)."""
    root = Path(libero_dir) / "bddl_files"
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: LIBERO's BDDL files are missing; run `make setup`")
    out = {}
    for suite, texts in SUITES.items():
        for path in sorted((root / suite).glob("*.bddl")):
            text = instruction_from_filename(path.name)
            if text in texts:
                match = re.search(r"\(:language\s+([^)]*)\)", path.read_text())
                if match is None:
                    raise ValueError(f"{path}: no (:language ...) clause")
                out[text] = match.group(1).strip()
    missing = [t for t in all_instructions() if t not in out]
    if missing:
        raise ValueError(f"{root}: no BDDL file for {len(missing)} instructions, e.g. {missing[0]!r}")
    return out
