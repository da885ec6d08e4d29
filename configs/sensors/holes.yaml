description: >
  The paper's Hole pattern (after RDF-GAN): highlight, black, spatter, small-block and semantic
  masks, each drawn with p = 0.5 and OR-ed, at least one applied.
model: holes
params:
  p_highlight: 0.5
  highlight_threshold: 210.0
  p_black: 0.5
  black_max: 5
  p_spatter: 0.5
  spatter_granularity: 8.0
  spatter_fraction: 0.05
  p_blocks: 0.5
  blocks_count: 3
  block_min_frac: 0.05
  block_max_frac: 0.2
  p_semantic: 0.5
  semantic_by: instance
  semantic_random: 2
  semantic_max_area: 0.25
  min_masks: 1
