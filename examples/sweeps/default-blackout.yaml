# The shipped default scenario (6 h, five nodes) with a squad-wide acoustic blackout of growing
# length from t = 1800 s, L-ALLIANCE and L-ALLIANCE with a longer impatience time.
name: default-blackout
scenario: default
parameters:
  blackout_s: [0, 1800, 3600]
  blackout_start_s: 1800
allocators:
  - lalliance
  - {kind: lalliance, label: lalliance-tau2x, params: {tau_periods: 60}}
seeds: 5
