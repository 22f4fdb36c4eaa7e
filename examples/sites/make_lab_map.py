#!/usr/bin/env python3
"""Writes lab_map.pgm and lab_map.yaml: lab.yaml's obstacles as a ROS map_server / Nav2 map.

Run once from this directory (`python3 make_lab_map.py`); the outputs are committed, so
nothing runs it at build or test time. The map is what map_saver writes: a binary (P5) PGM,
254 free, 0 occupied (205 would be unknown; this map has none), 5 cm pixels, origin
[-2.0, -1.0, 0.0] (the map frame is the floor frame moved by it), occupied_thresh 0.65,
free_thresh 0.25, negate 0. lab.yaml's keepout zones are not in the image: a keepout zone
is the site file's, not the map's.

A pixel is occupied when its centre is inside an obstacle. Every edge of lab.yaml's
rectangles is a whole number of 5 cm cells, so the image covers exactly their union.
"""

import re

RESOLUTION_M = 0.05
WIDTH_M, HEIGHT_M = 12.0, 8.0
FREE, OCCUPIED = 254, 0


def obstacle_rects(path):
    """The `rect: [x0, y0, x1, y1]` of every entry under `obstacles:` in a site file."""
    rects, section = [], None
    with open(path) as file:
        for line in file:
            key = re.match(r"^(\w+):", line)
            if key:
                section = key.group(1)
                continue
            rect = re.search(r"rect:\s*\[([^\]]*)\]", line)
            if section == "obstacles" and rect:
                rects.append([float(v) for v in rect.group(1).split(",")])
    return rects


def main():
    width = round(WIDTH_M / RESOLUTION_M)
    height = round(HEIGHT_M / RESOLUTION_M)
    # rows[r] is the cells of floor row r (from y = 0); the image's first row is the top.
    rows = [[FREE] * width for _ in range(height)]
    for x0, y0, x1, y1 in obstacle_rects("lab.yaml"):
        c0, c1 = round(x0 / RESOLUTION_M), round(x1 / RESOLUTION_M)
        r0, r1 = round(y0 / RESOLUTION_M), round(y1 / RESOLUTION_M)
        for r in range(max(r0, 0), min(r1, height)):
            for c in range(max(c0, 0), min(c1, width)):
                rows[r][c] = OCCUPIED
    with open("lab_map.pgm", "wb") as file:
        file.write(f"P5\n{width} {height}\n255\n".encode())
        for r in reversed(range(height)):
            file.write(bytes(rows[r]))
    with open("lab_map.yaml", "w") as file:
        file.write(
            "# lab.yaml's obstacles as a ROS map_server / Nav2 map (make_lab_map.py writes it).\n"
            "image: lab_map.pgm\n"
            "mode: trinary\n"
            f"resolution: {RESOLUTION_M}\n"
            "origin: [-2.0, -1.0, 0.0]\n"
            "negate: 0\n"
            "occupied_thresh: 0.65\n"
            "free_thresh: 0.25\n"
        )


if __name__ == "__main__":
    main()
