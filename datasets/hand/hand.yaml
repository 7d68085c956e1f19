# Four of the paper's fingers and a thumb on one 1 Mbit/s bus (16 drives): spfinger's
# example hand, not a built one. A mount is the finger's base (the abduction/flexion pivot
# O) in the palm frame, p_palm = R(rpy) p_finger + t. The fingers stand 30 mm apart along
# the palm's x (their flexion axes' direction: they curl towards -y); each may abduct only
# away from its neighbours (the limits narrow the parameter file's ±20°: a curled finger that abducts swings its tip the other way), which is what
# keeps the swept links of neighbours apart. The thumb sits beside the index, below the
# palm's top, far enough out that no pose of it meets the index: a thumb that can oppose
# the fingers needs limits that depend on the other fingers' poses, which spfinger does
# not model yet, so this example keeps the worst-case check clear instead.
schema: spfinger.hand/1
name: example hand (four fingers and a thumb)
bus: {bitrate: 1000000, period_s: 0.01, host_id: 127}
fingers:
  index:
    mechanism: paper_finger
    params: nominal
    node_ids: [1, 2, 3]
    mount: {xyz_mm: [-45, 0, 0], rpy_deg: [0, 0, 0]}
    limits: {m1: [-0.12, 0.03]}
  middle:
    mechanism: paper_finger
    params: nominal
    node_ids: [4, 5, 6]
    mount: {xyz_mm: [-15, 0, 4], rpy_deg: [0, 0, 0]}
    limits: {m1: [-0.03, 0.03]}
  ring:
    mechanism: paper_finger
    params: nominal
    node_ids: [7, 8, 9]
    mount: {xyz_mm: [15, 0, 2], rpy_deg: [0, 0, 0]}
    limits: {m1: [-0.03, 0.03]}
  little:
    mechanism: paper_finger
    params: nominal
    node_ids: [10, 11, 12]
    mount: {xyz_mm: [45, 0, -4], rpy_deg: [0, 0, 0]}
    limits: {m1: [-0.03, 0.12]}
  thumb:
    mechanism: thumb
    params: nominal
    node_ids: [13, 14, 15, 16]
    mount: {xyz_mm: [-140, 20, -60], rpy_deg: [0, -30, 0]}
