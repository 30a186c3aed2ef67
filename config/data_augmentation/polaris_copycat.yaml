# Copycat counter-measures for +training=train_polaris: data_augmentation=[polaris_copycat]
polaris_copycat:
  _target_: polaris_planner.nuplan.planning.training.data_augmentation.copycat_augmentor.PolarisCopycatAugmentor
  _convert_: 'all'

  augment_prob: 0.5            # probability of perturbing the ego's current pose and speed
  history_dropout_prob: 0.3    # probability of hiding the ego's past (current state kept)
  max_position_offset: 1.0     # [m] uniform offset per ego axis
  max_heading_offset: 0.15     # [rad]
  max_speed_fraction: 0.2      # current speed scaled by a factor in [1 - f, 1 + f]
  perturb_history: rigid       # rigid: the past moves with the pose; drift: it bends from the expert path into it
