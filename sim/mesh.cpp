#include "sim/mesh.hpp"

#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include <Eigen/Geometry>
#include <assimp/Importer.hpp>
#include <cmath>

#include "fmt/format.h"
#include "pipeline/io/errors.hpp"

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

TriangleMesh LoadMesh(const std::filesystem::path& path, double scale_to_mm) {
  if (!std::filesystem::exists(path)) {
    throw InputError(fmt::format("mesh file '{}' does not exist", path.string()));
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

}  // namespace twin::sim
