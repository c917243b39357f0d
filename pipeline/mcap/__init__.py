"""MCAP recordings: the bulk writer and reader, the protobuf channel codecs, atomic outputs, check and salvage."""
