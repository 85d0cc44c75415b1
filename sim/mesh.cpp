#include "sim/mesh.hpp"

#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <assimp/Exporter.hpp>
#include <assimp/Importer.hpp>
#include <cmath>
#include <fstream>
#include <stdexcept>
#include <tuple>

#include "fmt/format.h"
#include "pipeline/io/bytes.hpp"
#include "pipeline/io/errors.hpp"
#include "pipeline/io/files.hpp"
#include "pipeline/io/ply.hpp"
#include "sim/text.hpp"

namespace twin::sim {

size_t ValidateMesh(TriangleMesh* mesh, const std::string& name) {
  if (mesh->vertices_mm.empty()) throw InputError(fmt::format("mesh '{}' has no vertices", name));
  if (mesh->faces.empty()) throw InputError(fmt::format("mesh '{}' has no faces", name));
  for (size_t i = 0; i < mesh->vertices_mm.size(); ++i) {
    if (!mesh->vertices_mm[i].allFinite()) {
      throw InputError(fmt::format("mesh '{}' has a NaN or infinite vertex (index {})", name, i));
    }
  }
  const auto n = static_cast<int>(mesh->vertices_mm.size());
  if (!mesh->normals.empty() && mesh->normals.size() != mesh->vertices_mm.size()) {
    throw InputError(
        fmt::format("mesh '{}': {} normals for {} vertices", name, mesh->normals.size(), n));
  }
  if (!mesh->uvs.empty() && mesh->uvs.size() != mesh->vertices_mm.size()) {
    throw InputError(fmt::format("mesh '{}': {} UVs for {} vertices", name, mesh->uvs.size(), n));
  }
  if (!mesh->face_labels.empty() && mesh->face_labels.size() != mesh->faces.size()) {
    throw InputError(fmt::format("mesh '{}': {} face labels for {} faces", name,
                                 mesh->face_labels.size(), mesh->faces.size()));
  }
  std::vector<Eigen::Vector3i> kept;
  std::vector<uint8_t> kept_labels;
  std::vector<uint16_t> kept_materials;
  kept.reserve(mesh->faces.size());
  for (size_t f = 0; f < mesh->faces.size(); ++f) {
    const Eigen::Vector3i& t = mesh->faces[f];
    for (int k = 0; k < 3; ++k) {
      if (t[k] < 0 || t[k] >= n) {
        throw InputError(
            fmt::format("mesh '{}': face {} refers to vertex {} of {}", name, f, t[k], n));
      }
    }
    const Eigen::Vector3f& a = mesh->vertices_mm[t[0]];
    const double area2 = (mesh->vertices_mm[t[1]] - a).cross(mesh->vertices_mm[t[2]] - a).norm();
    if (!(area2 > 0)) continue;  // zero area: nothing to hit
    kept.push_back(t);
    if (!mesh->face_labels.empty()) kept_labels.push_back(mesh->face_labels[f]);
    if (!mesh->face_materials.empty()) kept_materials.push_back(mesh->face_materials[f]);
  }
  if (kept.empty())
    throw InputError(fmt::format("mesh '{}' has only degenerate (zero-area) faces", name));
  const size_t dropped = mesh->faces.size() - kept.size();
  mesh->faces = std::move(kept);
  if (!mesh->face_labels.empty()) mesh->face_labels = std::move(kept_labels);
  if (!mesh->face_materials.empty()) mesh->face_materials = std::move(kept_materials);
  return dropped;
}

MeshTopology InspectTopology(const TriangleMesh& mesh) {
  // Weld vertices at identical positions first: STL and OBJ loaders give each face its own
  // vertices (split by normals or UVs), which says nothing about the surface being open.
  std::vector<uint32_t> order(mesh.vertices_mm.size()), weld(mesh.vertices_mm.size());
  for (uint32_t i = 0; i < order.size(); ++i) order[i] = i;
  const auto less = [&](uint32_t a, uint32_t b) {
    const Eigen::Vector3f &p = mesh.vertices_mm[a], &q = mesh.vertices_mm[b];
    return std::tie(p.x(), p.y(), p.z()) < std::tie(q.x(), q.y(), q.z());
  };
  std::sort(order.begin(), order.end(), less);
  for (size_t i = 0; i < order.size(); ++i) {
    weld[order[i]] = (i > 0 && !less(order[i - 1], order[i])) ? weld[order[i - 1]] : order[i];
  }
  std::vector<uint64_t> edges;
  edges.reserve(3 * mesh.faces.size());
  for (const Eigen::Vector3i& f : mesh.faces) {
    for (int k = 0; k < 3; ++k) {
      const uint32_t a = weld[f[k]], b = weld[f[(k + 1) % 3]];
      edges.push_back((static_cast<uint64_t>(std::min(a, b)) << 32) | std::max(a, b));
    }
  }
  std::sort(edges.begin(), edges.end());
  MeshTopology t;
  for (size_t i = 0; i < edges.size();) {
    size_t j = i;
    while (j < edges.size() && edges[j] == edges[i]) ++j;
    t.boundary_edges += (j - i) == 1;
    t.nonmanifold_edges += (j - i) > 2;
    i = j;
  }
  return t;
}

void ExportMesh(const TriangleMesh& mesh, const std::filesystem::path& path,
                const std::string& format_id, const std::string& texture_file) {
  aiScene scene;  // owns and frees everything below
  scene.mRootNode = new aiNode();
  scene.mMaterials = new aiMaterial* [1] { new aiMaterial() };
  scene.mNumMaterials = 1;
  if (!texture_file.empty()) {
    const aiString tex(texture_file);
    scene.mMaterials[0]->AddProperty(&tex, AI_MATKEY_TEXTURE_DIFFUSE(0));
  }
  scene.mMeshes = new aiMesh* [1] { new aiMesh() };
  scene.mNumMeshes = 1;
  scene.mRootNode->mMeshes = new unsigned[1]{0};
  scene.mRootNode->mNumMeshes = 1;
  aiMesh* m = scene.mMeshes[0];
  m->mMaterialIndex = 0;
  m->mPrimitiveTypes = aiPrimitiveType_TRIANGLE;
  m->mNumVertices = static_cast<unsigned>(mesh.vertices_mm.size());
  m->mVertices = new aiVector3D[m->mNumVertices];
  if (!mesh.normals.empty()) m->mNormals = new aiVector3D[m->mNumVertices];
  if (!mesh.uvs.empty()) {
    m->mTextureCoords[0] = new aiVector3D[m->mNumVertices];
    m->mNumUVComponents[0] = 2;
  }
  for (unsigned i = 0; i < m->mNumVertices; ++i) {
    const Eigen::Vector3f& v = mesh.vertices_mm[i];
    m->mVertices[i] = aiVector3D(v.x(), v.y(), v.z());
    if (m->mNormals != nullptr)
      m->mNormals[i] = aiVector3D(mesh.normals[i].x(), mesh.normals[i].y(), mesh.normals[i].z());
    if (m->mTextureCoords[0] != nullptr)
      m->mTextureCoords[0][i] = aiVector3D(mesh.uvs[i].x(), mesh.uvs[i].y(), 0);
  }
  m->mNumFaces = static_cast<unsigned>(mesh.faces.size());
  m->mFaces = new aiFace[m->mNumFaces];
  for (unsigned f = 0; f < m->mNumFaces; ++f) {
    m->mFaces[f].mNumIndices = 3;
    m->mFaces[f].mIndices = new unsigned[3]{static_cast<unsigned>(mesh.faces[f][0]),
                                            static_cast<unsigned>(mesh.faces[f][1]),
                                            static_cast<unsigned>(mesh.faces[f][2])};
  }
  Assimp::Exporter exporter;
  if (exporter.Export(&scene, format_id, path.string()) != AI_SUCCESS) {
    throw InputError(
        fmt::format("cannot write mesh '{}': {}", path.string(), exporter.GetErrorString()));
  }
}

namespace {

TriangleMesh LoadMeshHere(const std::filesystem::path& path, double scale_to_mm) {
  // assimp's PLY reader loops for ever on some malformed headers: PLY files (by name or by their
  // first bytes, which assimp also goes by) are checked first.
  {
    std::ifstream in(path, std::ios::binary);
    char magic[3] = {};
    in.read(magic, 3);
    if (text::Lower(path.extension().string()) == ".ply" || std::string(magic, 3) == "ply") {
      if (const std::string why = io::PlyProblem(path); !why.empty())
        throw InputError(fmt::format("cannot load mesh '{}': {}", path.string(), why));
    }
  }
  Assimp::Importer importer;
  // No normal generation or vertex joining here: NaN checks must see the file's own data.
  const aiScene* scene =
      importer.ReadFile(path.string(), aiProcess_Triangulate | aiProcess_SortByPType);
  if (scene == nullptr) {
    throw InputError(
        fmt::format("cannot load mesh '{}': {}", path.string(), importer.GetErrorString()));
  }
  TriangleMesh mesh;
  for (unsigned i = 0; i < scene->mNumMaterials; ++i) {
    aiString name;
    scene->mMaterials[i]->Get(AI_MATKEY_NAME, name);
    mesh.material_names.emplace_back(name.C_Str());
  }
  bool all_normals = true, all_uvs = true;
  for (unsigned m = 0; m < scene->mNumMeshes; ++m) {
    all_normals = all_normals && scene->mMeshes[m]->HasNormals();
    all_uvs = all_uvs && scene->mMeshes[m]->HasTextureCoords(0);
  }
  // Flatten the node hierarchy so that per-node transforms of glTF/OBJ files apply.
  std::vector<std::pair<const aiNode*, aiMatrix4x4>> stack{{scene->mRootNode, aiMatrix4x4()}};
  while (!stack.empty()) {
    auto [node, parent] = stack.back();
    stack.pop_back();
    if (node == nullptr) continue;
    const aiMatrix4x4 world = parent * node->mTransformation;
    aiMatrix3x3 normal_m(world);
    normal_m.Inverse().Transpose();
    for (unsigned k = 0; k < node->mNumMeshes; ++k) {
      const aiMesh* am = scene->mMeshes[node->mMeshes[k]];
      if (!(am->mPrimitiveTypes & aiPrimitiveType_TRIANGLE)) continue;
      const int base = static_cast<int>(mesh.vertices_mm.size());
      for (unsigned v = 0; v < am->mNumVertices; ++v) {
        const aiVector3D p = world * am->mVertices[v];
        mesh.vertices_mm.emplace_back(static_cast<float>(p.x * scale_to_mm),
                                      static_cast<float>(p.y * scale_to_mm),
                                      static_cast<float>(p.z * scale_to_mm));
        if (all_normals) {
          aiVector3D nn = normal_m * am->mNormals[v];
          nn.Normalize();
          mesh.normals.emplace_back(nn.x, nn.y, nn.z);
        }
        if (all_uvs) mesh.uvs.emplace_back(am->mTextureCoords[0][v].x, am->mTextureCoords[0][v].y);
      }
      for (unsigned f = 0; f < am->mNumFaces; ++f) {
        const aiFace& face = am->mFaces[f];
        if (face.mNumIndices != 3) continue;
        mesh.faces.emplace_back(base + static_cast<int>(face.mIndices[0]),
                                base + static_cast<int>(face.mIndices[1]),
                                base + static_cast<int>(face.mIndices[2]));
        mesh.face_materials.push_back(static_cast<uint16_t>(am->mMaterialIndex));
      }
    }
    for (unsigned c = 0; c < node->mNumChildren; ++c) stack.emplace_back(node->mChildren[c], world);
  }
  if (mesh.faces.empty()) {
    throw InputError(fmt::format("mesh file '{}' has no triangle faces", path.string()));
  }
  return mesh;
}

// What LoadMeshHere gives, as bytes through the pipe of io::RunIsolated.
std::string Serialise(const TriangleMesh& m) {
  std::string out;
  io::PutArray(&out, m.vertices_mm);
  io::PutArray(&out, m.faces);
  io::PutArray(&out, m.normals);
  io::PutArray(&out, m.uvs);
  io::PutArray(&out, m.face_materials);
  std::vector<char> names;
  for (const std::string& n : m.material_names)
    names.insert(names.end(), n.c_str(), n.c_str() + n.size() + 1);
  io::PutArray(&out, names);
  return out;
}

TriangleMesh Deserialise(const std::string& in) {
  TriangleMesh m;
  size_t at = 0;
  io::TakeArray(in, &at, &m.vertices_mm);
  io::TakeArray(in, &at, &m.faces);
  io::TakeArray(in, &at, &m.normals);
  io::TakeArray(in, &at, &m.uvs);
  io::TakeArray(in, &at, &m.face_materials);
  std::vector<char> names;
  io::TakeArray(in, &at, &names);
  for (size_t i = 0; i < names.size();) {
    const std::string n(names.data() + i);
    m.material_names.push_back(n);
    i += n.size() + 1;
  }
  return m;
}

}  // namespace

TriangleMesh LoadMesh(const std::filesystem::path& path, double scale_to_mm) {
  if (!io::Exists(path)) {
    throw InputError(fmt::format("mesh file '{}' does not exist", path.string()));
  }
  // assimp 5.2 crashes on some malformed files (fuzzing found OFF files that make it read
  // freed memory): it runs in a child process. Time limit: 60 s and 10 s a MB (real meshes of
  // 50 MB load in seconds).
  std::error_code ec;
  const double size_mb = static_cast<double>(std::filesystem::file_size(path, ec)) / 1e6;
  const std::string what = fmt::format("cannot load mesh '{}'", path.string());
  const std::string bytes = io::RunIsolated(
      [&] { return Serialise(LoadMeshHere(path, scale_to_mm)); }, what, 60 + 10 * size_mb);
  try {
    return Deserialise(bytes);
  } catch (const std::runtime_error&) {
    throw InputError(what + ": the reader's answer was cut short");
  }
}

double UnitScaleToMm(const std::string& u) {
  if (u == "mm") return 1.0;
  if (u == "um") return 1e-3;
  if (u == "cm") return 10.0;
  if (u == "m") return 1000.0;
  return 0;
}

}  // namespace twin::sim
