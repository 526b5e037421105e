# MAN baseline: hand-written rules for the bin-sorting cell (schema: gtn_torch/baselines/manual.py).
# Written as a designer would from docs/bin_sorting.md and the paper (Sec. VI). Frame: the source bin's
# origin is the centre of its floor (inside 260 x 260 mm, so the inner wall faces are at +-0.13); a box
# closer than 60 mm to a wall face (|x| or |y| > 0.07) is "near" it; near two walls is a corner, which
# must be cleared (press_shift) before picking. The box's centre rests 25 mm above the floor.
# Facts from perception: barcode_face (top / bottom / side), scanned, product (A -> target bin,
# B -> sorting slots). "held": suction on and the box within 50 mm of the cup. First match wins.
format_version: 1
application: bin_sorting
description: hand-written position / fact rules for pick_bin / press_shift / flip / scan / drop_bin / sort
rules:
  # ---------------- a held box
  - name: held_barcode_on_top
    when:
      gripper: true
      facts: {scanned: false, barcode_face: top}
      poses: [{of: box, frame: tool, dist: [0.0, 0.05]}]
    then: {skill: flip}
  - name: held_not_scanned
    when:
      gripper: true
      facts: {scanned: false, barcode_face: [bottom, side]}
      poses: [{of: box, frame: tool, dist: [0.0, 0.05]}]
    then: {skill: scan}
  - name: held_product_a
    when:
      gripper: true
      facts: {scanned: true, product: A}
      poses: [{of: box, frame: tool, dist: [0.0, 0.05]}]
    then: {skill: drop_bin}
  - name: held_product_b
    when:
      gripper: true
      facts: {scanned: true, product: B}
      poses: [{of: box, frame: tool, dist: [0.0, 0.05]}]
    then: {skill: sort}
  # ---------------- the box in the source bin: corners first
  - name: corner_pp
    when:
      facts: {scanned: false}
      poses: [{of: box, frame: source_bin, x: [0.07, 0.13], y: [0.07, 0.13], z: [0.0, 0.08]}]
    then: {skill: press_shift, branch: corner_pp}
  - name: corner_pn
    when:
      facts: {scanned: false}
      poses: [{of: box, frame: source_bin, x: [0.07, 0.13], y: [-0.13, -0.07], z: [0.0, 0.08]}]
    then: {skill: press_shift, branch: corner_pn}
  - name: corner_np
    when:
      facts: {scanned: false}
      poses: [{of: box, frame: source_bin, x: [-0.13, -0.07], y: [0.07, 0.13], z: [0.0, 0.08]}]
    then: {skill: press_shift, branch: corner_np}
  - name: corner_nn
    when:
      facts: {scanned: false}
      poses: [{of: box, frame: source_bin, x: [-0.13, -0.07], y: [-0.13, -0.07], z: [0.0, 0.08]}]
    then: {skill: press_shift, branch: corner_nn}
  # ---------------- next to one wall: the tilted pick
  - name: wall_xp
    when:
      facts: {scanned: false}
      poses: [{of: box, frame: source_bin, x: [0.07, 0.13], y: [-0.13, 0.13], z: [0.0, 0.08]}]
    then: {skill: pick_bin, branch: wall_xp}
  - name: wall_xn
    when:
      facts: {scanned: false}
      poses: [{of: box, frame: source_bin, x: [-0.13, -0.07], y: [-0.13, 0.13], z: [0.0, 0.08]}]
    then: {skill: pick_bin, branch: wall_xn}
  - name: wall_yp
    when:
      facts: {scanned: false}
      poses: [{of: box, frame: source_bin, x: [-0.13, 0.13], y: [0.07, 0.13], z: [0.0, 0.08]}]
    then: {skill: pick_bin, branch: wall_yp}
  - name: wall_yn
    when:
      facts: {scanned: false}
      poses: [{of: box, frame: source_bin, x: [-0.13, 0.13], y: [-0.13, -0.07], z: [0.0, 0.08]}]
    then: {skill: pick_bin, branch: wall_yn}
  # ---------------- elsewhere in the bin
  - name: centre
    when:
      facts: {scanned: false}
      poses: [{of: box, frame: source_bin, x: [-0.13, 0.13], y: [-0.13, 0.13], z: [0.0, 0.08]}]
    then: {skill: pick_bin, branch: centre}
