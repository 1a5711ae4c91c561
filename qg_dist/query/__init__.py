"""The retrieval method: lift masks through max-weight maps, fuse across views, cluster."""
