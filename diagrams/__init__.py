"""Diagram builders: the station, walkout and assembly diagrams, batched walkout runners."""
