# A warehouse: 30 × 20 m, two banks of six shelf rows (1 m deep, 10 m long) with
# 1.6 m aisles, a 3 m cross-aisle between the banks, two pillars in it, a charging bay and
# an office robots keep out of, and one aisle limited to 0.3 m/s.
# `fleet demo --site examples/sites/warehouse.yaml`
name: warehouse
bounds: { width_m: 30.0, height_m: 20.0 }
obstacles:
  - { name: shelf-A1, rect: [3.0, 3.0, 13.0, 4.0] }
  - { name: shelf-A2, rect: [3.0, 5.6, 13.0, 6.6] }
  - { name: shelf-A3, rect: [3.0, 8.2, 13.0, 9.2] }
  - { name: shelf-A4, rect: [3.0, 10.8, 13.0, 11.8] }
  - { name: shelf-A5, rect: [3.0, 13.4, 13.0, 14.4] }
  - { name: shelf-A6, rect: [3.0, 16.0, 13.0, 17.0] }
  - { name: shelf-B1, rect: [16.0, 3.0, 26.0, 4.0] }
  - { name: shelf-B2, rect: [16.0, 5.6, 26.0, 6.6] }
  - { name: shelf-B3, rect: [16.0, 8.2, 26.0, 9.2] }
  - { name: shelf-B4, rect: [16.0, 10.8, 26.0, 11.8] }
  - { name: shelf-B5, rect: [16.0, 13.4, 26.0, 14.4] }
  - { name: shelf-B6, rect: [16.0, 16.0, 26.0, 17.0] }
  - { name: pillar-1, rect: [14.3, 7.3, 14.7, 7.7] }
  - { name: pillar-2, rect: [14.3, 12.3, 14.7, 12.7] }
keepout:
  - { name: charging-bay, rect: [27.5, 0.0, 30.0, 2.5] }
  - { name: office, polygon: [[0.0, 18.0], [2.5, 18.0], [2.5, 20.0], [0.0, 20.0]] }
speed_zones:
  - { name: aisle-A1, max_speed_m_per_s: 0.3, rect: [3.0, 4.0, 13.0, 5.6] }
