# MAN baseline: hand-written rules for the assembly cell (schema: gtn_torch/baselines/manual.py).
# Written as a designer would from docs/assembly.md and the paper (Sec. VI), with Euler-angle bounds
# read off the robot's pose display (scipy "xyz": roll, pitch, yaw in degrees). Frames: the platform's
# origin is the centre of its top face (x along the robot's x, its -y edge at y = -0.12 is the
# boundary); the cap's centre rests 22 mm above it. First match wins.
#
# Designer's notes:
#  - "held": gripper closed and the cap within 35 mm of the tool.
#  - tool pointing down (top grasp): roll near +-180, pitch near 0. Tool horizontal (side grasp at the
#    boundary): the display shows pitch near -90.
#  - cap standing: roll and pitch within 15 deg of 0. Cap lying: the display shows pitch near +-90,
#    or (after a side drop) roll near +-90, so each "lying" condition needs two rules.
#  - held lying cap, in the tool's frame: pitch near 90; yaw near 0 = opening toward the tool's -x
#    side (turn +90: opening_right), yaw near 180 = opening toward +x (opening_left).
#  - the verdict (fact inspection_ok) says peg (true) or pallet (false).
format_version: 1
application: assembly
description: hand-written Euler-angle rules for pick / re_orient / translate / attach / drop
rules:
  # ---------------- a held cap, top grasp (tool down)
  - name: held_lying_top_to_pallet_a
    when:
      gripper: true
      facts: {inspection_ok: false}
      poses:
        - {of: cap, frame: tool, dist: [0.0, 0.035]}
        - {of: tool, roll: [[150, 180], [-180, -150]], pitch: [-30, 30]}
        - {of: cap, pitch: [[-90, -70], [70, 90]]}
    then: {skill: drop, branch: from_top}
  - name: held_lying_top_to_pallet_b
    when:
      gripper: true
      facts: {inspection_ok: false}
      poses:
        - {of: cap, frame: tool, dist: [0.0, 0.035]}
        - {of: tool, roll: [[150, 180], [-180, -150]], pitch: [-30, 30]}
        - {of: cap, roll: [[70, 110], [-110, -70]]}
    then: {skill: drop, branch: from_top}
  - name: held_lying_top_opening_right
    when:
      gripper: true
      facts: {inspection_ok: true}
      poses:
        - {of: cap, frame: tool, dist: [0.0, 0.035], pitch: [60, 90], yaw: [-60, 60]}
        - {of: tool, roll: [[150, 180], [-180, -150]], pitch: [-30, 30]}
    then: {skill: re_orient, branch: opening_right}
  - name: held_lying_top_opening_left
    when:
      gripper: true
      facts: {inspection_ok: true}
      poses:
        - {of: cap, frame: tool, dist: [0.0, 0.035], pitch: [60, 90], yaw: [[120, 180], [-180, -120]]}
        - {of: tool, roll: [[150, 180], [-180, -150]], pitch: [-30, 30]}
    then: {skill: re_orient, branch: opening_left}
  - name: held_standing_top_to_peg
    when:
      gripper: true
      facts: {inspection_ok: true}
      poses:
        - {of: cap, frame: tool, dist: [0.0, 0.035]}
        - {of: tool, roll: [[150, 180], [-180, -150]], pitch: [-30, 30]}
        - {of: cap, roll: [-15, 15], pitch: [-15, 15]}
    then: {skill: attach}
  - name: held_standing_top_to_boundary
    when:
      gripper: true
      facts: {inspection_ok: false}
      poses:
        - {of: cap, frame: tool, dist: [0.0, 0.035]}
        - {of: tool, roll: [[150, 180], [-180, -150]], pitch: [-30, 30]}
        - {of: cap, roll: [-15, 15], pitch: [-15, 15]}
    then: {skill: translate}
  # ---------------- a held cap, side grasp (tool horizontal)
  - name: held_standing_side_to_peg
    when:
      gripper: true
      facts: {inspection_ok: true}
      poses:
        - {of: cap, frame: tool, dist: [0.0, 0.035]}
        - {of: tool, pitch: [[-90, -60], [60, 90]]}
        - {of: cap, roll: [-15, 15], pitch: [-15, 15]}
    then: {skill: attach}
  - name: held_standing_side_to_pallet
    when:
      gripper: true
      facts: {inspection_ok: false}
      poses:
        - {of: cap, frame: tool, dist: [0.0, 0.035]}
        - {of: tool, pitch: [[-90, -60], [60, 90]]}
        - {of: cap, roll: [-15, 15], pitch: [-15, 15]}
    then: {skill: drop, branch: from_side}
  # ---------------- the cap on the platform (top within 45 mm of the surface)
  - name: platform_lying_a
    when:
      poses:
        - {of: cap, frame: platform, x: [-0.10, 0.10], y: [-0.12, 0.12], z: [0.0, 0.045]}
        - {of: cap, pitch: [[-90, -70], [70, 90]]}
    then: {skill: pick, branch: lying}
  - name: platform_lying_b
    when:
      poses:
        - {of: cap, frame: platform, x: [-0.10, 0.10], y: [-0.12, 0.12], z: [0.0, 0.045]}
        - {of: cap, roll: [[70, 110], [-110, -70]]}
    then: {skill: pick, branch: lying}
  - name: platform_standing_at_boundary_to_pallet
    when:
      facts: {inspection_ok: false}
      poses:
        # 10-32 mm inside the -y edge, away from the corners, square to the edge (yaw mod 90 within 12)
        - {of: cap, frame: platform, x: [-0.06, 0.06], y: [-0.110, -0.088], z: [0.0, 0.045]}
        - of: cap
          frame: platform  # square to the platform's edge, which turns with the platform
          roll: [-15, 15]
          pitch: [-15, 15]
          yaw: [[-12, 12], [78, 102], [168, 180], [-180, -168], [-102, -78]]
    then: {skill: pick, branch: boundary}
  - name: platform_standing
    when:
      poses:
        - {of: cap, frame: platform, x: [-0.10, 0.10], y: [-0.12, 0.12], z: [0.0, 0.045]}
        - {of: cap, roll: [-15, 15], pitch: [-15, 15]}
    then: {skill: pick, branch: standing}
