# The lab as a Nav2 map (lab_map.yaml: its walls, tables, bench and pillar as an occupancy
# grid) with what a map cannot say on top: the laser cell robots keep out of, a parked cart,
# and a slow doorway. The bounds are the map's extent (12 × 8 m); coordinates are in the
# floor frame, whose origin is the map's lower-left corner (map frame (-2.0, -1.0)).
name: lab-on-map
map: lab_map.yaml
obstacles:
  - { name: cart, rect: [3.0, 6.5, 3.8, 7.1] }
keepout:
  - { name: laser-cell, rect: [10.5, 0.0, 12.0, 1.5] }
speed_zones:
  - { name: doorway, max_speed_m_per_s: 0.3, rect: [5.5, 3.0, 6.5, 4.0] }
