# Two fingers that exist only as description files (no code): the paper's flexion linkage
# without abduction (two_dof.mechanism.json, motors m2 and m3) and a thumb whose base turns
# about the palm's x through a 2:1 reduction (thumb_side.mechanism.json). Each takes the
# paper finger's parameter file.
schema: spfinger.hand/1
name: description-only variants
bus: {bitrate: 1000000, period_s: 0.01, host_id: 127}
fingers:
  flexor:
    mechanism: two_dof.mechanism.json
    params: nominal
    node_ids: [1, 2]
    mount: {xyz_mm: [0, 0, 0], rpy_deg: [0, 0, 0]}
  thumb:
    mechanism: thumb_side.mechanism.json
    params: nominal
    node_ids: [3, 4, 5, 6]
    mount: {xyz_mm: [-120, 20, -60], rpy_deg: [0, -30, 0]}
