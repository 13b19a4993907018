"""Draw the package import graph of Surveyor as SVG (``docs/architecture.svg``).

    .venv/bin/python docs/import_graph.py [OUT.svg]

The graph is built from the code with grimp (the import-graph library under import-linter), so
it shows the imports that exist, not the intended ones. Boxes are the packages in their
import-linter layer order (pyproject.toml), top to bottom; an arrow A → B means some module of A
imports some module of B. An arrow pointing up would be a layer violation (``lint-imports``
fails on it).
"""

from __future__ import annotations

import html
import sys
import tomllib
from pathlib import Path

import grimp

ROOT = Path(__file__).resolve().parents[1]
UTILITIES = ("surveyor.errors", "surveyor.progress", "surveyor.fileio", "surveyor.terminal")
BOX_W, BOX_H, GAP_X, GAP_Y, MARGIN = 190, 36, 40, 44, 30


def layers() -> list[list[str]]:
    """The packages, one row per import-linter layer (siblings side by side), then the shared
    utilities."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["importlinter"]
    layer_list = next(c for c in config["contracts"] if c["type"] == "layers")["layers"]
    rows = [[m.strip() for m in layer.replace("|", ":").split(":")] for layer in layer_list]
    # The calibration core sits on geometry only (its own contract): beside survey, above geometry.
    rows[[r[0] for r in rows].index("surveyor.survey")].append("calib_wizard (core)")
    return [*rows, ["utilities"]]


def package_of(module: str, names: list[str]) -> str | None:
    if module.split(".")[0] == "calib_wizard" and not module.startswith("calib_wizard.ui"):
        return "calib_wizard (core)"
    if module in UTILITIES or module == "surveyor" or module == "surveyor.__main__":
        return "utilities" if module in UTILITIES else None
    best = max((n for n in names if module == n or module.startswith(n + ".")), key=len, default=None)
    return best


def package_edges(names: list[str]) -> set[tuple[str, str]]:
    graph = grimp.build_graph("surveyor", "db", "calib_wizard", cache_dir=None)
    edges = set()
    for importer in graph.modules:
        a = package_of(importer, names)
        for imported in graph.find_modules_directly_imported_by(importer):
            b = package_of(imported, names)
            if a and b and a != b:
                edges.add((a, b))
    return edges


def svg(rows: list[list[str]], edges: set[tuple[str, str]]) -> str:
    width = MARGIN * 2 + max(len(r) for r in rows) * (BOX_W + GAP_X) - GAP_X + 220 + 2 * BOX_W
    height = MARGIN * 2 + len(rows) * (BOX_H + GAP_Y) - GAP_Y
    centre: dict[str, tuple[float, float]] = {}
    parts = []
    for i, row in enumerate(rows):
        row_w = len(row) * (BOX_W + GAP_X) - GAP_X
        x0 = (width - 220 - row_w) / 2
        y = MARGIN + i * (BOX_H + GAP_Y)
        for j, name in enumerate(row):
            x = x0 + j * (BOX_W + GAP_X)
            centre[name] = (x + BOX_W / 2, y + BOX_H / 2)
            fill = "#fde9d9" if name in ("surveyor.ui", "calib_wizard.ui", "surveyor.qt") else (
                "#eeeeee" if name == "utilities" else "#dbe9f6")
            parts.append(f'<rect x="{x:.0f}" y="{y:.0f}" width="{BOX_W}" height="{BOX_H}" rx="6" '
                         f'fill="{fill}" stroke="#446"/>')
            parts.append(f'<text x="{x + BOX_W / 2:.0f}" y="{y + BOX_H / 2 + 5:.0f}" '
                         f'text-anchor="middle">{html.escape(name)}</text>')
    lines = []
    row_of = {name: i for i, row in enumerate(rows) for name in row}
    fan: dict[str, int] = {}
    for a, b in sorted(edges, key=lambda e: (row_of[e[0]], row_of[e[1]], e)):
        (x1, y1), (x2, y2) = centre[a], centre[b]
        span = row_of[b] - row_of[a]
        colour = "#c00" if span < 0 else ("#bbb" if b == "utilities" else "#557")
        # Spread the arrows along the boxes' edges; edges that skip layers leave and enter the boxes
        # at their sides and bow out in proportion to how many they skip, clear of the boxes between.
        k_out, k_in = fan.get(a + ">", 0), fan.get(b + "<", 0)
        fan[a + ">"], fan[b + "<"] = k_out + 1, k_in + 1
        side = 1 if (k_out % 2) else -1
        if abs(span) <= 1 or abs(x2 - x1) > BOX_W:  # the next layer (or beside): top to bottom
            sx = x1 + ((k_out % 7) - 3) * BOX_W / 8
            ex = x2 + ((k_in % 7) - 3) * BOX_W / 8
            sy, ey = y1 + BOX_H / 2, y2 - BOX_H / 2
            cx, cy = (sx + ex) / 2, (sy + ey) / 2
        else:  # from the side of the box, round the boxes in between (the curve's apex is halfway)
            sx, ex = x1 + side * BOX_W / 2, x2 + side * BOX_W / 2
            sy, ey = y1 + ((k_out % 5) - 2) * 5, y2 + ((k_in % 5) - 2) * 5
            cx, cy = (sx + ex) / 2 + side * (30 + 18 * abs(span) + 6 * (k_out % 4)), (sy + ey) / 2
        lines.append(f'<path d="M{sx:.0f},{sy:.0f} Q{cx:.0f},{cy:.0f} {ex:.0f},{ey:.0f}" fill="none" '
                     f'stroke="{colour}" stroke-width="1" stroke-opacity="0.8" marker-end="url(#arrow)"/>')
    legend = [f'<text x="{width - 210}" y="{MARGIN + 16}">A → B: A imports B</text>',
              f'<text x="{width - 210}" y="{MARGIN + 36}" fill="#888">grey: shared utilities</text>',
              f'<text x="{width - 210}" y="{MARGIN + 56}" fill="#c00">red: upward (a violation)</text>',
              f'<text x="{width - 210}" y="{MARGIN + 76}" fill="#a60">orange boxes: Qt</text>']
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0f}" height="{height:.0f}" '
            f'font-family="sans-serif" font-size="13">'
            '<defs><marker id="arrow" viewBox="0 0 10 10" refX="10" refY="5" markerWidth="7" '
            'markerHeight="7" orient="auto-start-reverse"><path d="M0,0 L10,5 L0,10 z" fill="#557"/></marker>'
            '</defs><rect width="100%" height="100%" fill="white"/>'
            f'{"".join(lines)}{"".join(parts)}{"".join(legend)}</svg>\n')


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else ROOT / "docs" / "architecture.svg"
    rows = layers()
    names = [n for row in rows for n in row]
    edges = package_edges(names)
    out.write_text(svg(rows, edges), encoding="utf-8")
    row_of = {name: i for i, row in enumerate(rows) for name in row}
    upward = sorted((a, b) for a, b in edges if row_of[b] < row_of[a])
    print(f"wrote {out}: {len(names)} packages, {len(edges)} import edges, {len(upward)} upward {upward}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
