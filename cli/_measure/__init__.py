"""The parts of `flatport measure`: frame sources, the measurement geometry, the session file, the exports, the
local HTTP server, and the page (static/)."""
