"""Building blocks shared by the learners (torch layers); imports nothing else of sb3_cacc."""
