// MCAP (mcap.dev/spec, major version 0) for ROS 2: profile "ros2", ros2msg schemas, CDR
// messages. The writer puts schemas, channels and messages into compressed chunks, each followed
// by its message indexes, then a summary (schemas, channels, statistics, chunk indexes) with
// summary offsets, so that readers can seek. The reader walks the data section in order and
// checks every length, CRC and reference on the way.
#include <fmt/format.h>
#include <lz4frame.h>
#include <zlib.h>
#include <zstd.h>

#include <algorithm>
#include <cstring>
#include <fstream>

#include "pipeline/bag/bag_internal.hpp"
#include "pipeline/bag/cdr.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"

namespace twin::bag {
namespace {

namespace fs = std::filesystem;

constexpr char kMagic[] = "\x89MCAP0\r\n";
enum Op : uint8_t {
  kHeader = 0x01,
  kFooter = 0x02,
  kSchema = 0x03,
  kChannel = 0x04,
  kMessage = 0x05,
  kChunk = 0x06,
  kMessageIndex = 0x07,
  kChunkIndex = 0x08,
  kStatistics = 0x0B,
  kSummaryOffset = 0x0E,
  kDataEnd = 0x0F,
};

// Little-endian record content.
struct Out {
  std::string s;
  template <typename T>
  Out& Put(T v) {
    s.append(reinterpret_cast<const char*>(&v), sizeof v);
    return *this;
  }
  Out& Str(std::string_view v) {
    Put<uint32_t>(static_cast<uint32_t>(v.size()));
    s.append(v);
    return *this;
  }
};

std::string Record(uint8_t op, const std::string& content) {
  Out o;
  o.Put(op).Put<uint64_t>(content.size());
  o.s += content;
  return o.s;
}

uint32_t Crc(uint32_t crc, std::string_view bytes) {
  return static_cast<uint32_t>(
      crc32(crc, reinterpret_cast<const Bytef*>(bytes.data()), static_cast<uInt>(bytes.size())));
}

// `compression` as MCAP names it: "zstd", "lz4", or "" for none.
std::string Compress(const std::string& compression, int level, const std::string& in) {
  if (compression.empty()) return in;
  std::string out;
  if (compression == "zstd") {
    out.resize(ZSTD_compressBound(in.size()));
    const size_t n = ZSTD_compress(out.data(), out.size(), in.data(), in.size(), level);
    if (ZSTD_isError(n)) throw std::runtime_error(ZSTD_getErrorName(n));
    out.resize(n);
  } else {
    LZ4F_preferences_t prefs{};
    prefs.frameInfo.contentSize = in.size();
    out.resize(LZ4F_compressFrameBound(in.size(), &prefs));
    const size_t n = LZ4F_compressFrame(out.data(), out.size(), in.data(), in.size(), &prefs);
    if (LZ4F_isError(n)) throw std::runtime_error(LZ4F_getErrorName(n));
    out.resize(n);
  }
  return out;
}

class McapWriter : public BagWriter {
 public:
  McapWriter(const fs::path& path, const BagWriteOptions& o)
      : path_(path),
        tmp_(io::TempName(path)),
        o_(o),
        compression_(o.compression == "none" ? "" : o.compression) {
    out_.open(tmp_, std::ios::binary | std::ios::trunc);
    if (!out_) throw InputError(fmt::format("cannot write '{}'", path.string()));
    Emit(std::string(kMagic, 8));
    Out h;
    h.Str("ros2").Str("mscs-twin");
    Emit(Record(kHeader, h.s));
  }
  ~McapWriter() override {
    if (!closed_) {
      out_.close();
      std::error_code ec;
      fs::remove(tmp_, ec);
    }
  }

  void Write(const BagMessage& m) override {
    const std::string type = RosType2(m.message);
    auto schema = schemas_.find(type);
    if (schema == schemas_.end()) {
      const uint16_t id = static_cast<uint16_t>(schemas_.size() + 1);
      schema = schemas_.emplace(type, id).first;
      Out s;
      s.Put<uint16_t>(id).Str(type).Str("ros2msg").Str(Ros2Definition(type));
      schema_records_.push_back(Record(kSchema, s.s));
      chunk_ += schema_records_.back();
    }
    auto channel = channels_.find(m.topic);
    if (channel == channels_.end()) {
      if (channels_.size() == 65535) throw InputError("an MCAP file holds at most 65535 topics");
      const uint16_t id = static_cast<uint16_t>(channels_.size() + 1);
      channel = channels_.emplace(m.topic, id).first;
      Out c;
      c.Put<uint16_t>(id).Put<uint16_t>(schema->second).Str(m.topic).Str("cdr").Put<uint32_t>(0);
      channel_records_.push_back(Record(kChannel, c.s));
      chunk_ += channel_records_.back();
    } else if (channel_types_[channel->second] != type) {
      throw InputError(fmt::format("topic '{}' carries {} and {}: one type a topic", m.topic,
                                   channel_types_[channel->second], type));
    }
    channel_types_[channel->second] = type;
    const uint16_t ch = channel->second;
    const std::string data = EncodeCdr(m.message);
    Out msg;
    msg.Put<uint16_t>(ch)
        .Put<uint32_t>(sequence_[ch]++)
        .Put<uint64_t>(m.log_time_ns)
        .Put<uint64_t>(m.log_time_ns);
    msg.s += data;
    index_[ch].push_back({m.log_time_ns, chunk_.size()});
    chunk_ += Record(kMessage, msg.s);
    chunk_start_ = chunk_messages_ == 0 ? m.log_time_ns : std::min(chunk_start_, m.log_time_ns);
    chunk_end_ = chunk_messages_ == 0 ? m.log_time_ns : std::max(chunk_end_, m.log_time_ns);
    ++chunk_messages_;
    start_ = count_ == 0 ? m.log_time_ns : std::min(start_, m.log_time_ns);
    end_ = count_ == 0 ? m.log_time_ns : std::max(end_, m.log_time_ns);
    ++count_;
    ++per_channel_[ch];
    if (chunk_.size() >= o_.chunk_bytes) FlushChunk();
  }

  void Close() override {
    FlushChunk();
    Out de;
    de.Put<uint32_t>(data_crc_);
    Emit(Record(kDataEnd, de.s));
    // The summary: each group's records, then where each group is.
    const uint64_t summary_start = pos_;
    summary_crc_ = 0;
    in_summary_ = true;
    std::vector<std::tuple<uint8_t, uint64_t, uint64_t>> groups;
    auto group = [&](uint8_t op, const std::vector<std::string>& records) {
      if (records.empty()) return;
      const uint64_t at = pos_;
      for (const std::string& r : records) Emit(r);
      groups.emplace_back(op, at, pos_ - at);
    };
    group(kSchema, schema_records_);
    group(kChannel, channel_records_);
    Out st;
    st.Put<uint64_t>(count_)
        .Put<uint16_t>(static_cast<uint16_t>(schemas_.size()))
        .Put<uint32_t>(static_cast<uint32_t>(channels_.size()))
        .Put<uint32_t>(0)
        .Put<uint32_t>(0)
        .Put<uint32_t>(static_cast<uint32_t>(chunk_indexes_.size()))
        .Put<uint64_t>(start_)
        .Put<uint64_t>(end_)
        .Put<uint32_t>(static_cast<uint32_t>(per_channel_.size() * 10));
    for (const auto& [ch, n] : per_channel_) st.Put<uint16_t>(ch).Put<uint64_t>(n);
    group(kStatistics, {Record(kStatistics, st.s)});
    group(kChunkIndex, chunk_indexes_);
    const uint64_t offsets_start = pos_;
    for (const auto& [op, at, length] : groups) {
      Out so;
      so.Put<uint8_t>(op).Put<uint64_t>(at).Put<uint64_t>(length);
      Emit(Record(kSummaryOffset, so.s));
    }
    Out f;
    f.Put<uint8_t>(kFooter)
        .Put<uint64_t>(20)
        .Put<uint64_t>(summary_start)
        .Put<uint64_t>(offsets_start);
    Emit(f.s);
    Out crc;
    crc.Put<uint32_t>(summary_crc_);
    Emit(crc.s);
    Emit(std::string(kMagic, 8));
    out_.close();
    if (!out_) throw InputError(fmt::format("cannot write '{}' (disk full?)", path_.string()));
    CommitBag(tmp_, path_);
    closed_ = true;
  }

 private:
  void Emit(const std::string& bytes) {
    out_.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    if (!out_) throw InputError(fmt::format("cannot write '{}' (disk full?)", path_.string()));
    if (in_summary_)
      summary_crc_ = Crc(summary_crc_, bytes);
    else
      data_crc_ = Crc(data_crc_, bytes);
    pos_ += bytes.size();
  }

  void FlushChunk() {
    if (chunk_.empty()) return;
    const std::string packed = Compress(compression_, o_.zstd_level, chunk_);
    Out c;
    c.Put<uint64_t>(chunk_start_)
        .Put<uint64_t>(chunk_end_)
        .Put<uint64_t>(chunk_.size())
        .Put<uint32_t>(Crc(0, chunk_))
        .Str(compression_)
        .Put<uint64_t>(packed.size());
    const uint64_t chunk_at = pos_;
    Emit(Record(kChunk, c.s + packed));
    const uint64_t chunk_length = pos_ - chunk_at;
    Out offsets;
    const uint64_t index_at = pos_;
    for (const auto& [ch, entries] : index_) {
      Out mi;
      mi.Put<uint16_t>(ch).Put<uint32_t>(static_cast<uint32_t>(entries.size() * 16));
      for (const auto& [t, at] : entries) mi.Put<uint64_t>(t).Put<uint64_t>(at);
      offsets.Put<uint16_t>(ch).Put<uint64_t>(pos_);
      Emit(Record(kMessageIndex, mi.s));
    }
    Out ci;
    ci.Put<uint64_t>(chunk_start_)
        .Put<uint64_t>(chunk_end_)
        .Put<uint64_t>(chunk_at)
        .Put<uint64_t>(chunk_length)
        .Put<uint32_t>(static_cast<uint32_t>(offsets.s.size()));
    ci.s += offsets.s;
    ci.Put<uint64_t>(pos_ - index_at)
        .Str(compression_)
        .Put<uint64_t>(packed.size())
        .Put<uint64_t>(chunk_.size());
    chunk_indexes_.push_back(Record(kChunkIndex, ci.s));
    chunk_.clear();
    index_.clear();
    chunk_messages_ = 0;
  }

  fs::path path_, tmp_;
  BagWriteOptions o_;
  std::string compression_;  // as the chunks name it: "" for none
  std::ofstream out_;
  uint64_t pos_ = 0;
  uint32_t data_crc_ = 0, summary_crc_ = 0;
  bool in_summary_ = false, closed_ = false;
  std::map<std::string, uint16_t> schemas_, channels_;
  std::map<uint16_t, std::string> channel_types_;
  std::map<uint16_t, uint32_t> sequence_;
  std::vector<std::string> schema_records_, channel_records_, chunk_indexes_;
  std::string chunk_;
  std::map<uint16_t, std::vector<std::pair<uint64_t, uint64_t>>> index_;
  uint64_t chunk_start_ = 0, chunk_end_ = 0, chunk_messages_ = 0;
  uint64_t start_ = 0, end_ = 0, count_ = 0;
  std::map<uint16_t, uint64_t> per_channel_;
};

// Bounds-checked little-endian fields of one record's content; `what` names the record.
class In {
 public:
  In(std::string_view s, const char* what) : s_(s), what_(what) {}
  template <typename T>
  T Get() {
    Need(sizeof(T));
    T v;
    std::memcpy(&v, s_.data() + at_, sizeof v);
    at_ += sizeof v;
    return v;
  }
  std::string_view Bytes(uint64_t n) {
    Need(n);
    std::string_view v = s_.substr(at_, n);
    at_ += n;
    return v;
  }
  std::string Str() { return std::string(Bytes(Get<uint32_t>())); }
  std::string_view Rest() { return Bytes(s_.size() - at_); }

 private:
  void Need(uint64_t n) const {
    if (n > s_.size() - at_) throw std::runtime_error(std::string("a short ") + what_ + " record");
  }
  std::string_view s_;
  const char* what_;
  size_t at_ = 0;
};

struct McapState {
  std::map<uint16_t, std::pair<std::string, std::string>> schemas;  // id -> name, encoding
  struct Channel {
    uint16_t schema = 0;
    std::string topic, encoding;
  };
  std::map<uint16_t, Channel> channels;
  const std::set<std::string>* wanted = nullptr;
  BagContents* out = nullptr;
};

void OnSchema(std::string_view content, McapState* s) {
  In in(content, "Schema");
  const uint16_t id = in.Get<uint16_t>();
  std::string name = in.Str(), encoding = in.Str();
  in.Bytes(in.Get<uint32_t>());
  if (id == 0) throw std::runtime_error("a Schema record with id 0");
  s->schemas[id] = {std::move(name), std::move(encoding)};
}

void OnChannel(std::string_view content, McapState* s) {
  In in(content, "Channel");
  const uint16_t id = in.Get<uint16_t>();
  McapState::Channel c;
  c.schema = in.Get<uint16_t>();
  c.topic = in.Str();
  c.encoding = in.Str();
  in.Bytes(in.Get<uint32_t>());  // metadata
  if (c.schema != 0 && !s->schemas.count(c.schema))
    throw std::runtime_error(
        fmt::format("channel '{}' names schema {}, which is not defined", c.topic, c.schema));
  s->channels[id] = std::move(c);
}

void OnMessage(std::string_view content, McapState* s) {
  In in(content, "Message");
  const uint16_t ch = in.Get<uint16_t>();
  in.Get<uint32_t>();
  const uint64_t log_time = in.Get<uint64_t>();
  in.Get<uint64_t>();
  const auto c = s->channels.find(ch);
  if (c == s->channels.end())
    throw std::runtime_error(fmt::format("a message on channel {}, which is not defined", ch));
  const std::string& topic = c->second.topic;
  const std::string schema = c->second.schema ? s->schemas.at(c->second.schema).first : "";
  TopicInfo& info = s->out->topics[topic];
  // ROS 1's spelling of the type, as ReadBag promises.
  info.type = schema;
  if (const size_t m = info.type.find("/msg/"); m != std::string::npos) info.type.erase(m, 4);
  ++info.count;
  if (!s->wanted->empty() && !s->wanted->count(topic)) return;
  if (c->second.encoding != "cdr" || !IsKnownRos2Type(schema))
    throw InputError(fmt::format("topic '{}' carries {} ({}), which the bench does not read", topic,
                                 schema.empty() ? "schemaless data" : schema, c->second.encoding));
  try {
    s->out->messages.push_back({topic, log_time, DecodeCdr(schema, in.Rest())});
  } catch (const std::runtime_error& e) {
    throw std::runtime_error(
        fmt::format("a {} on '{}' does not decode: {}", schema, topic, e.what()));
  }
}

std::string Decompress(const std::string& compression, std::string_view in, uint64_t size) {
  if (compression.empty()) {
    if (in.size() != size) throw std::runtime_error("an uncompressed chunk of the wrong size");
    return std::string(in);
  }
  if (static_cast<double>(size) > io::MemoryLimitMb(0) * 1e6)
    throw std::runtime_error(fmt::format("a chunk of {} uncompressed, over the memory limit",
                                         io::HumanBytes(static_cast<double>(size))));
  std::string out(size, '\0');
  if (compression == "zstd") {
    const size_t n = ZSTD_decompress(out.data(), out.size(), in.data(), in.size());
    if (ZSTD_isError(n) || n != size)
      throw std::runtime_error(
          fmt::format("a zstd chunk does not decompress to its {} bytes{}", size,
                      ZSTD_isError(n) ? std::string(": ") + ZSTD_getErrorName(n) : ""));
  } else if (compression == "lz4") {
    LZ4F_dctx* ctx = nullptr;
    if (LZ4F_isError(LZ4F_createDecompressionContext(&ctx, LZ4F_VERSION)))
      throw std::runtime_error("lz4: no context");
    size_t dst = out.size(), src = in.size();
    const size_t r = LZ4F_decompress(ctx, out.data(), &dst, in.data(), &src, nullptr);
    LZ4F_freeDecompressionContext(ctx);
    if (LZ4F_isError(r) || r != 0 || dst != size || src != in.size())
      throw std::runtime_error(
          fmt::format("an lz4 chunk does not decompress to its {} bytes", size));
  } else {
    throw std::runtime_error(
        fmt::format("a chunk compressed with '{}' (zstd, lz4 or none)", compression));
  }
  return out;
}

void OnChunk(std::string_view content, McapState* s) {
  In in(content, "Chunk");
  in.Get<uint64_t>();
  in.Get<uint64_t>();
  const uint64_t size = in.Get<uint64_t>();
  const uint32_t crc = in.Get<uint32_t>();
  const std::string compression = in.Str();
  const std::string_view packed = in.Bytes(in.Get<uint64_t>());
  const std::string records = Decompress(compression, packed, size);
  if (crc != 0 && Crc(0, records) != crc) throw std::runtime_error("a chunk fails its CRC");
  In r(records, "chunked");
  for (size_t left = records.size(); left > 0;) {
    const uint8_t op = r.Get<uint8_t>();
    const uint64_t n = r.Get<uint64_t>();
    if (n > left - 9) throw std::runtime_error("a record runs past the end of its chunk");
    const std::string_view body = r.Bytes(n);
    left -= 9 + n;
    if (op == kSchema)
      OnSchema(body, s);
    else if (op == kChannel)
      OnChannel(body, s);
    else if (op == kMessage)
      OnMessage(body, s);
    else
      throw std::runtime_error(fmt::format("a record of opcode 0x{:02x} inside a chunk", op));
  }
}

}  // namespace

std::unique_ptr<BagWriter> OpenMcap(const fs::path& path, const BagWriteOptions& o) {
  return std::make_unique<McapWriter>(path, o);
}

BagContents ReadMcap(const fs::path& path, const std::set<std::string>& topics) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw InputError(fmt::format("cannot read '{}'", path.string()));
  std::error_code ec;
  const uint64_t file_size = fs::file_size(path, ec);
  if (ec) throw InputError(fmt::format("cannot read '{}'", path.string()));
  BagContents contents;
  McapState s;
  s.wanted = &topics;
  s.out = &contents;
  uint64_t at = 0;
  uint32_t data_crc = 0;
  bool data_ended = false;
  try {
    char magic[8];
    if (file_size < 8 || !f.read(magic, 8) || std::memcmp(magic, kMagic, 8) != 0)
      throw std::runtime_error("does not start with MCAP's magic (not an MCAP file)");
    data_crc = Crc(0, std::string_view(magic, 8));
    at = 8;
    std::string body;
    for (bool first = true;; first = false) {
      char head[9];
      if (file_size - at < 9 || !f.read(head, 9))
        throw std::runtime_error(fmt::format("ends at byte {} inside the records (truncated)", at));
      const uint8_t op = static_cast<uint8_t>(head[0]);
      uint64_t n;
      std::memcpy(&n, head + 1, 8);
      if (n > file_size - at - 9)
        throw std::runtime_error(fmt::format(
            "a record at byte {} claims {} bytes, past the end of the file (truncated)", at, n));
      if (first && op != kHeader) throw std::runtime_error("its first record is not a Header");
      body.resize(n);
      if (!f.read(body.data(), static_cast<std::streamsize>(n)))
        throw std::runtime_error(fmt::format("cannot read the record at byte {}", at));
      if (!data_ended && op != kDataEnd) {
        data_crc = Crc(Crc(data_crc, std::string_view(head, 9)), body);
      }
      at += 9 + n;
      if (op == kFooter) break;
      if (first) {
        In h(body, "Header");
        const std::string profile = h.Str();
        if (!profile.empty() && profile != "ros2" && profile != "ros1")
          throw std::runtime_error(fmt::format("profile '{}' (ros2 is read)", profile));
      }
      if (data_ended) continue;  // the summary repeats what the data section held
      if (op == kSchema)
        OnSchema(body, &s);
      else if (op == kChannel)
        OnChannel(body, &s);
      else if (op == kMessage)
        OnMessage(body, &s);
      else if (op == kChunk)
        OnChunk(body, &s);
      else if (op == kDataEnd) {
        In d(body, "DataEnd");
        const uint32_t crc = d.Get<uint32_t>();
        if (crc != 0 && crc != data_crc)
          throw std::runtime_error("its data section fails its CRC (corrupt)");
        data_ended = true;
      }
    }
    char tail[8];
    if (!f.read(tail, 8) || std::memcmp(tail, kMagic, 8) != 0 || at + 8 != file_size)
      throw std::runtime_error("does not end with the Footer and MCAP's magic (truncated?)");
  } catch (const std::runtime_error& e) {  // InputError among them: each names the bag once
    throw InputError(fmt::format("bag '{}': {}", path.string(), e.what()));
  }
  std::stable_sort(
      contents.messages.begin(), contents.messages.end(),
      [](const BagMessage& a, const BagMessage& b) { return a.log_time_ns < b.log_time_ns; });
  return contents;
}

}  // namespace twin::bag
