"""2D text-query segmenters: one protocol (qg_dist.segment.base.Segmenter), several implementations."""
