# The CMU motion capture database as converted to BVH (cgspeed): 31 joints, Hips at the root.
# Its clavicle is LeftShoulder; the upper arm starts at LeftArm.
name: cmu
joints:
  pelvis: Hips
  spine: Spine
  chest: Spine1
  neck: Neck1
  head: Head
  head_top: {end_site: Head}
  collar_l: LeftShoulder
  shoulder_l: LeftArm
  elbow_l: LeftForeArm
  wrist_l: LeftHand
  hip_l: LeftUpLeg
  knee_l: LeftLeg
  ankle_l: LeftFoot
  toe_l: LeftToeBase
  collar_r: RightShoulder
  shoulder_r: RightArm
  elbow_r: RightForeArm
  wrist_r: RightHand
  hip_r: RightUpLeg
  knee_r: RightLeg
  ankle_r: RightFoot
  toe_r: RightToeBase
