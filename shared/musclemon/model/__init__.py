"""The musculoskeletal model and the muscle chain: MSM geometry (obstacle-set wrapping), static optimization
(eq. 5), the Hill-type muscle model (eq. 6-9), muscle states, summaries, and BedChain (paper §2.3-2.4)."""
