# Two allocators against frame loss and squad size on the small generated MCM scenario
# (1 survey vehicle, 2 or 4 reacquisition vehicles, 600 m x 400 m, 3 mines):
# 3 x 2 x 2 points, 6 seeds each, 72 runs of about a second of CPU each.
#   d2caf sweep examples/sweeps/loss-vs-allocator.yaml --out sweep-out
name: loss-vs-allocator
generator: small-squad
parameters:
  frame_loss: [0.0, 0.2, 0.4]      # channel.loss.base_loss, on every frame
  reacquire_vehicles: [2, 4]       # squad size 3 or 5
  mines: 3
allocators: [lalliance, auction]
seeds: 6
