"""docs/openapi.yaml -> a C++ source holding it as JSON, for GET /v1/openapi.json.

Usage: embed_openapi.py SPEC.yaml OUT.cpp (run by server/CMakeLists.txt at build time with
Debian's python3 and python3-yaml). The spec stays one YAML file that people edit; fluorod
serves exactly it.
"""
import json
import sys

import yaml

DELIM = "fluoro_spec"
CHUNK = 8000  # characters a raw string literal, well under any compiler's limit


def main() -> None:
    src, out = sys.argv[1], sys.argv[2]
    with open(src, encoding="utf-8") as f:
        spec = yaml.safe_load(f)
    if not isinstance(spec, dict) or "openapi" not in spec:
        sys.exit(f"{src}: not an OpenAPI document (no 'openapi' key)")
    text = json.dumps(spec, ensure_ascii=False, separators=(",", ":"))
    if f"){DELIM}\"" in text:
        sys.exit(f"{src}: holds the raw string's delimiter )" + DELIM)
    parts = [text[i:i + CHUNK] for i in range(0, len(text), CHUNK)]
    body = ",\n".join(f'R"{DELIM}({p}){DELIM}"' for p in parts)
    with open(out, "w", encoding="utf-8") as f:
        f.write(f"// Generated from {src} by server/embed_openapi.py: do not edit.\n"
                "#include <string>\n\n#include \"openapi.h\"\n\nnamespace fluoro::server {\n\n"
                "const std::string& openapi_json() {\n"
                f"  static const char* const parts[] = {{\n{body}}};\n"
                "  static const std::string joined = [] {\n"
                "    std::string s;\n"
                "    for (const char* p : parts) s += p;\n"
                "    return s;\n"
                "  }();\n"
                "  return joined;\n}\n\n}  // namespace fluoro::server\n")


if __name__ == "__main__":
    main()
