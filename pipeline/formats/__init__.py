"""Raw captures in: the BP3010, NMEA, UBX and text-log parsers, and the ingest that writes them as MCAP channels."""
