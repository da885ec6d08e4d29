# Defaults of `datagen render` (datagen/service.py). Command-line flags override these.
#
# Sample count per shard: 256 rows of 640x480 (QOI RGB + float32 / uint16 maps as Arrow nested lists,
# ~14 MB per row before zstd, ~1.7 MB after) make shards of ~430 MB. One row per row group: the
# trainer's loader reads a shuffled sample by decompressing exactly that row, in the one DataLoader
# worker that decodes it (larger row groups are decompressed whole by every worker that needs one of
# their rows); the footer grows to ~570 KiB a shard (docs/shard_codecs.md "Loader").
shard_size: 256
row_group_size: 1

# RGB path tracing: 4 spp + OIDN denoise is visually close to an spp512 reference at ~1/10 the
# cost (docs/mitsuba.md §13).
spp: 4
denoise: true

# Global seed S when --seed is not given (sample i depends only on (S, i)).
seed: 0

# Worker recycling (local engine): a worker process is replaced after this many samples or when
# its resident memory exceeds this bound, so memory stays flat over long runs.
max_samples_per_worker: 500
max_worker_rss_mb: 4096

# Default sensor set per scene family: the first pattern (fnmatch) matching the scene name wins.
# Each preset becomes a raw_<preset> column. ToF + Mixed for warehouses (dark packaging is the
# failure mode to learn), ToF + holes for indoor rooms, a 64-beam LiDAR and its 16/4-beam
# line subsamplings for streets.
default_sensors:
  - match: "warehouse*"
    sensors: [tof_ds77c, mixed_ds77c]
  - match: "indoor*"
    sensors: [tof_ds77c, holes]
  - match: "street*"
    sensors: [lidar_hdl64, lidar_hdl64_16, lidar_hdl64_4]
  - match: "*"
    sensors: [tof_ds77c]
