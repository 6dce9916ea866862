#pragma once
// The web page's files (daemon/web/*), embedded into mapkeepd at build time
// (daemon/web/embed.cmake generates web_assets.cpp), so the page needs nothing outside the
// binary: no install step, no CDN.

#include <cstddef>
#include <string>

namespace mapkeep::daemon {

struct WebAsset {
  const char* name;          // "index.html"
  const char* content_type;  // "text/html; charset=utf-8"
  const unsigned char* data;
  size_t size;
};

/// The embedded file of that name, nullptr when there is none.
const WebAsset* FindWebAsset(const std::string& name);

}  // namespace mapkeep::daemon
