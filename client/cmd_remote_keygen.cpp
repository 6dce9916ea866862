// mapkeep keygen --out NAME: a CURVE key pair for a robot, an operator or the server
// (NAME.key secret, mode 0600; NAME.pub public, goes into the server's auth.clients).

#include "client/cli.h"
#include "proto/keys.h"

namespace mapkeep::cli {
namespace {

int Run(const std::string& out, const Globals& g) {
  auto k = proto::GenerateKeyPair();
  if (!k.ok()) return PrintError(g, k.status());
  if (auto st = proto::WriteKeyFiles(out, *k); !st.ok()) return PrintError(g, st);
  if (g.json) {
    PrintJson({{"public_key", k->public_key}, {"secret_file", out + ".key"}, {"public_file", out + ".pub"}});
  } else {
    std::printf("wrote %s.key (secret, keep it on this machine) and %s.pub\npublic key: %s\n", out.c_str(), out.c_str(),
                k->public_key.c_str());
  }
  return 0;
}

void Setup(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand("keygen", "make a CURVE key pair (NAME.key + NAME.pub)");
  cmd->add_flag("--json", g.json, "machine-readable output (the protocol's document)");
  auto out = std::make_shared<std::string>();
  cmd->add_option("--out", *out, "path prefix of the key files")->required();
  cmd->callback([out, &g] { Exit(Run(*out, g)); });
}
const Registration kReg("remote-09-keygen", Setup);

}  // namespace
}  // namespace mapkeep::cli
