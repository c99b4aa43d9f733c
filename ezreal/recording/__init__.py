"""Record the bus into MCAP and play it back (issue 15).

Pure cores beside thin Zenoh wrappers, each module one job:

1. channels.py  which model, JSON schema and schema version belong to a stream: MCAP's schema and
                channel records for it;
2. envelope.py  a cheap look inside a payload (envelope, type, version, stamp) without validating it:
                the publisher's stamp for the MCAP publish time, and a reason for a malformed one;
3. writer.py    (stream, payload bytes, receive time, stamp) -> chunked, indexed MCAP, flushed to the
                OS after every chunk and at least every flush period, so a killed recorder leaves a
                readable file up to its last chunk;
4. reader.py    an MCAP file back as messages, also one a killed recorder left unfinished (read
                linearly up to its last complete chunk), and its summary (`ezreal record info`);
5. recorder.py  the Zenoh side of recording: one subscriber on ezreal/<robot>/** that only hands raw
                payloads to a writer thread;
6. schedule.py  recorded times -> a publish plan: timed (original gaps / rate) or lockstep frames;
7. player.py    the Zenoh side of replay: publish a plan, in lockstep waiting for the live answer.
"""
