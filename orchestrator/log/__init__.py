"""A run's MCAP log: `recorder` writes it (crash-safe chunks, metadata, attachments), `format`
says what a log holds (the record, the result, the format versions it reads) and `reader`
reads it back, message by message.
"""
