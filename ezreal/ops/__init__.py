"""Operations: starting, supervising, securing and inspecting a running stack.

supervisor.py keeps the services of `ezreal up` alive; launch.py starts one service process;
tls.py and acl_audit.py are the remote profile's certificates and ACL log; introspect.py decodes
the bus for `ezreal topic`; procstat.py reads a process's CPU time for the benchmarks.
"""
