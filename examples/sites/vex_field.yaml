# A VEX field (12 ft, 3.66 m square) with its structures: the centre ladder robots cannot
# drive under, and a goal post in each alliance's half.
name: vex-field
bounds: { width_m: 3.66, height_m: 3.66 }
obstacles:
  - { name: ladder, polygon: [[1.83, 1.48], [2.18, 1.83], [1.83, 2.18], [1.48, 1.83]] }
  - { name: goal-red, rect: [0.55, 2.95, 0.75, 3.15] }
  - { name: goal-blue, rect: [2.91, 0.51, 3.11, 0.71] }
