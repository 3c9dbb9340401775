"""Pieces a user would add, built in a test's directory from the shipped ones."""

import xml.etree.ElementTree as ET

from ccb.models.furniture import SHIPPED_DIR


def one_legged(directory, name="bench", action="screw"):
    """A table of one leg, `name`.sdf and `name`.yaml in `directory`, from the shipped
    table's files with the other legs taken out; the leg connects by `action`."""
    directory.mkdir(parents=True, exist_ok=True)
    ET.register_namespace("drake", "http://drake.mit.edu")
    root = ET.fromstring((SHIPPED_DIR / "table.sdf").read_text())
    top = root.find("model")
    top.set("name", name)
    for model in list(top.findall("model")):
        if model.get("name") in ("leg1", "leg2", "leg3"):
            top.remove(model)
    (directory / f"{name}.sdf").write_text(ET.tostring(root, encoding="unicode"))
    text = (SHIPPED_DIR / "table.yaml").read_text().replace("name: table", f"name: {name}")
    text = text.replace("action: screw", f"action: {action}")
    keep = [
        line
        for line in text.splitlines()
        if not any(f"leg{i}" in line for i in (1, 2, 3)) and "interchangeable" not in line
    ]
    (directory / f"{name}.yaml").write_text("\n".join(keep) + "\n")
    return directory
