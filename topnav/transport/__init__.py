"""Transport: how operators talk and how their traffic is kept.

``bus`` (the one Zenoh session factory, key expressions, the msgpack codec), ``runtime``
(what every operator process shares: arguments, parameters, clean shutdown), ``recording``
(MCAP: record, read, summarise) and ``dataflow`` (the dataflow file and the supervisor that
runs its operators).

May import: ``topnav.params``, ``topnav.files``, ``topnav.progress``. No algorithm:
nothing from perception, mapping, navigation, viewers or tasks.
"""
