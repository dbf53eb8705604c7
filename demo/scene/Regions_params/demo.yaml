demo_UTM_SYSTEM: 49N
demo_UAV_PLACES:
  - p1
demo_HIGH_REF_PATH: ./Data/Reference_map/demo/ref.tif
demo_HIGH_DSM_PATH: ./Data/Reference_map/demo/dsm.tif
demo_HIGH_REF_initialX: 694800
demo_HIGH_REF_initialY: 3130700
demo_HIGH_REF_resolution: 0.5
demo_HIGH_DSM_resolution: 0.5
demo_HIGH_REF_COORDINATE:
  - 0.0
  - 0.0
demo_HIGH_DSM_COORDINATE:
  - 0.0
  - 0.0
