# The whole fixed allocation benchmark set (what `python -m benchmarks --full` runs):
#   d2caf sweep benchmarks/allocation-fixed-set.yaml --workers 2 --out out/alloc-fixed
# (--resume goes on after an interruption; --rerun 4x10/10001 runs one instance alone)
name: allocation-fixed-set
benchmark: allocation
seeds: fixed            # 10001..10100: judge here, never tune here (tuning: `seeds: tuning`)
# sizes: every size of the fixed set (2 x 5 ... 8 x 40) when not given
allocators:
  - lalliance
  - auction
  - cbba
  - solo
  - oracle              # the oracle's plan, followed by every vehicle
