"""The app: the `trilha` command, the glue from maps to planners, benchmarks.

Later the asyncio companion service lives here too: vehicle link (MAVSDK), sensor
intake, decision loop and mission API. It imports `planners` and `mapping`, and reaches
`sitl` only over the network.
"""
