"""What a person watches: `live` (the Foxglove WebSocket server of a running swarm), `replay`
(a logged run served the same way), `scene` (messages into scene frames), `channels` and
`foxglove` (the typed channels a view and an MCAP log share), `layouts/` (the shipped Foxglove
layout) and `cli` (`pvfh-view`). The foxglove-sdk is imported only when a view starts.
"""
