# A lab: 12 × 8 m, a wall down the middle with a 1 m doorway, a room in the east half behind
# a second doorway, tables, a pillar, and a laser cell robots keep out of.
name: lab
bounds: { width_m: 12.0, height_m: 8.0 }
obstacles:
  - { name: wall-west-south, rect: [5.95, 0.0, 6.05, 3.0] }
  - { name: wall-west-north, rect: [5.95, 4.0, 6.05, 8.0] }
  - { name: wall-room-west, rect: [6.05, 3.95, 8.5, 4.05] }
  - { name: wall-room-east, rect: [9.5, 3.95, 12.0, 4.05] }
  - { name: table-1, rect: [1.0, 1.0, 2.5, 1.8] }
  - { name: table-2, rect: [1.0, 5.5, 2.5, 6.3] }
  - { name: table-3, rect: [3.5, 2.5, 4.5, 3.3] }
  - { name: bench, rect: [7.0, 6.8, 10.0, 7.5] }
  - { name: pillar, rect: [8.0, 1.8, 8.4, 2.2] }
keepout:
  - { name: laser-cell, rect: [10.5, 0.0, 12.0, 1.5] }
