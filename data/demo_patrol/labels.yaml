version: 1
origin_ns: 1700000000000000000
bag: patrol_bag
laps:
- [0.0, 35.0]
- [35.0, 70.0]
- [70.0, 104.0]
states:
  door_open:
    description: 'room door: open (false: closed)'
    in_view:
    - [0.0, 6.0]
    - [35.0, 41.0]
    - [70.0, 76.0]
    holds:
    - [3.0, 6.0]
    - [35.0, 37.0]
    - [73.5, 76.0]
  light_on:
    description: 'light: on (false: off)'
    in_view:
    - [7.0, 13.0]
    - [42.0, 48.0]
    - [77.0, 83.0]
    holds:
    - [9.5, 13.0]
    - [42.0, 45.5]
    - [79.0, 83.0]
  water_running:
    description: 'water: running (false: not running)'
    in_view:
    - [14.0, 20.0]
    - [49.0, 55.0]
    - [84.0, 90.0]
    holds:
    - [16.0, 20.0]
    - [49.0, 53.0]
    - [87.0, 90.0]
  display_on:
    description: 'display: on (false: off)'
    in_view:
    - [21.0, 27.0]
    - [56.0, 62.0]
    - [91.0, 97.0]
    holds:
    - [25.0, 27.0]
    - [56.0, 58.5]
    - [94.0, 97.0]
  kitchen_clean:
    description: 'kitchen clean: clean (false: messy)'
    in_view:
    - [28.0, 34.0]
    - [63.0, 69.0]
    - [98.0, 104.0]
    holds:
    - [31.0, 34.0]
    - [63.0, 66.0]
    - [100.5, 104.0]
