"""The protocol core (protocol/SPEC.md): what the client and the server share, each defined once.

| module        | SPEC.md | what it holds                                                          |
|---------------|---------|------------------------------------------------------------------------|
| `wire`        | 2.1, 3  | frames, msgpack with the ndarray extension, request bounds, transports |
| `errors`      | 8       | the error codes and the exception of each                              |
| `spaces`      | 4       | spaces and their batches                                               |
| `access`      | 6       | the five access models and which calls each permits                    |
| `episodes`    | 6       | the episode rule: terminated, truncated at the horizon                 |
| `transitions` | 7.3–7.4 | a drawn transition, and a batch of them                                |

The thin client (`rlbench`) and the server (`rlbench_server`) build on these; neither redefines them.
"""
